"""Regression: equal-length std_msgs/String messages with different content decode distinctly.

(The batch decoder groups messages whose structural bytes agree; a string's content must be part
of those bytes, or every status/JSON message of one length came back as the first one.)
"""

from __future__ import annotations

import json

from rosbags.typesys import Stores, get_typestore

from flexarm_ros.io.cdr import decode_messages


def test_equal_length_strings_decode_to_their_own_content() -> None:
    ts = get_typestore(Stores.ROS2_JAZZY)
    string = ts.types["std_msgs/msg/String"]
    texts = [json.dumps({"t": i}) for i in range(20)]  # 10 of length 8, 10 of length 9
    raw = [bytes(ts.serialize_cdr(string(data=t), "std_msgs/msg/String")) for t in texts]
    decoded = decode_messages("std_msgs/msg/String", raw)
    assert decoded.fields["data"] == texts
