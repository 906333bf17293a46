"""Bench: SYNC/PDO cycle rate and jitter of the CiA 402 bridge, beside a bare python-can loop.

All in one run, on python-can's ``virtual`` bus (and, with ``--udp``, on ``udp_multicast`` over
the loopback as used by the node tests):

* bare python-can: a responder thread answers each SYNC with two 8-byte frames (the drive's two
  TPDOs); the master sends RPDO + SYNC and blocks in ``recv`` until both answers are in —
  the ceiling for any Python master on this bus;
* bridge, lock-step: ``DriveBridge.cycle`` + ``wait_sample`` against the emulated drive (a
  canopen LocalNode stepping PlantSimulator per SYNC) as fast as it goes;
* bridge, real time: the bridge's own cycle thread at fixed rates: SYNC interval jitter,
  SYNC → sample latency and the share of SYNCs sent before the previous answer was in.

Usage: ``.venv/bin/python bench/bench_bridge.py [--seconds 2] [--udp]``.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
import uuid

import can
import canopen
import numpy as np

from flexarm_ros.io.cia402 import BridgeConfig, DriveBridge, DriveScaling
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.plant_simulator import PlantSimulator
from flexarm_ros.testing.cia402_emulator import DEFAULT_EDS, EmulatedDrive

UDP_GROUP = "239.74.163.2"


def _bus_kwargs(kind: str) -> dict:
    if kind == "virtual":
        return {"interface": "virtual", "channel": f"bench-{uuid.uuid4().hex}"}
    return {"interface": "udp_multicast", "channel": UDP_GROUP, "port": 40000 + uuid.uuid4().int % 20000}


def _stats(values: np.ndarray) -> str:
    us = 1e6 * values
    return (f"median {np.median(us):7.1f} us  p99 {np.percentile(us, 99):7.1f} us  "
            f"max {us.max():8.1f} us  std {us.std():6.1f} us")


def bare_loop(kind: str, seconds: float) -> None:
    kwargs = _bus_kwargs(kind)
    master, slave = can.Bus(**kwargs), can.Bus(**kwargs)
    stop = threading.Event()

    def responder() -> None:
        tpdo = [can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False),
                can.Message(arbitration_id=0x281, data=bytes(8), is_extended_id=False)]
        while not stop.is_set():
            msg = slave.recv(0.1)
            if msg is not None and msg.arbitration_id == 0x80:
                for frame in tpdo:
                    slave.send(frame)

    thread = threading.Thread(target=responder, daemon=True)
    thread.start()
    rpdo = can.Message(arbitration_id=0x201, data=bytes(4), is_extended_id=False)
    sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
    rtt = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        master.send(rpdo)
        master.send(sync)
        got = 0
        while got < 2:
            msg = master.recv(1.0)
            if msg is None:
                break
            if msg.arbitration_id in (0x181, 0x281):
                got += 1
        rtt.append(time.perf_counter() - t0)
    stop.set()
    thread.join()
    master.shutdown()
    slave.shutdown()
    rtt_a = np.array(rtt)
    print(f"  bare python-can  {kind:13s} {len(rtt_a) / seconds:8.0f} cycles/s   round trip {_stats(rtt_a)}")


class Rig:
    def __init__(self, kind: str, rate: float) -> None:
        params = load_arm_parameters(str(DEFAULT_EDS.parent / "arm.yaml"))
        family = build_family(params.replace(coupling_stiffness=math.inf), (0.19,), n_modes=2,
                              damping=0.015, actuator=ActuatorModel(bandwidth=2 * math.pi * 800, damping=0.7))
        kwargs = _bus_kwargs(kind)
        self.drive_net = canopen.Network().connect(**kwargs)
        self.drive = EmulatedDrive(PlantSimulator(family.at(0.19).plant, 1.0 / rate), self.drive_net)
        self.bridge_net = canopen.Network().connect(**kwargs)
        config = BridgeConfig(eds_file=DEFAULT_EDS, sample_rate=rate, scaling=DriveScaling(),
                              accel_object=(0x2100, 0))
        self.bridge = DriveBridge(config, network=self.bridge_net)
        self.bridge.open()
        self.bridge.request_enable()
        for _ in range(10):
            self.bridge.wait_sample(self.bridge.cycle(), 1.0)

    def close(self) -> None:
        self.bridge.close()
        self.drive_net.disconnect()
        self.bridge_net.disconnect()


def bridge_lock_step(kind: str, seconds: float) -> None:
    rig = Rig(kind, 1000.0)
    try:
        times = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            rig.bridge.command(0.01)
            sample = rig.bridge.wait_sample(rig.bridge.cycle(), 1.0)
            assert sample is not None
            times.append(time.perf_counter() - t0)
        t = np.array(times)
        print(f"  bridge lock-step {kind:13s} {len(t) / seconds:8.0f} cycles/s   cycle      {_stats(t)}")
    finally:
        rig.close()


def bridge_real_time(kind: str, rate: float, seconds: float) -> None:
    rig = Rig(kind, rate)
    try:
        b = rig.bridge
        b.record_timing = True
        cycles0, samples0, missed0 = b.cycle_index, b.samples_received, b.missed_samples
        b.start()
        time.sleep(seconds)
        b.stop()
        b.record_timing = False
        cycles = b.cycle_index - cycles0
        intervals = np.array(b.sync_intervals[1:])
        latency = np.array(b.latencies)
        late = (b.missed_samples - missed0) / max(cycles, 1)
        print(f"  bridge real time {kind:13s} {rate:6.0f} Hz: {cycles / seconds:7.0f} SYNC/s, "
              f"{(b.samples_received - samples0) / seconds:7.0f} samples/s, {100 * late:4.1f} % answered late, "
              f"overruns {b.cycle_overruns}")
        print(f"      SYNC interval  {_stats(intervals)}")
        print(f"      SYNC → sample  {_stats(latency)}")
    finally:
        rig.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--udp", action="store_true", help="also run on udp_multicast (loopback)")
    args = parser.parse_args()
    kinds = ["virtual", "udp_multicast"] if args.udp else ["virtual"]
    print(f"bench_bridge: {args.seconds:g} s per measurement")
    for kind in kinds:
        bare_loop(kind, args.seconds)
        bridge_lock_step(kind, args.seconds)
        for rate in (500.0, 1000.0, 2000.0):
            bridge_real_time(kind, rate, args.seconds)


if __name__ == "__main__":
    main()
