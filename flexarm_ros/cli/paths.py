"""Locate the package's data files (``config/*.yaml``) in a source checkout or an install."""

from __future__ import annotations

from pathlib import Path

from flexarm_ros.errors import ConfigError

__all__ = ["PACKAGE_NAME", "default_config_path"]

#: Name of the ROS package (its share directory is ``share/<PACKAGE_NAME>``).
PACKAGE_NAME = "flexarm_ros"


def default_config_path(name: str) -> Path:
    """Path of the configuration file ``name`` shipped with the package (e.g. ``'arm.yaml'``).

    Looks first in the source checkout (``<repo>/config/<name>``, next to the ``flexarm_ros``
    package directory), then in the installed share directory
    ``share/flexarm_ros/config/<name>`` found through ``ament_index_python``.

    Parameters
    ----------
    name : str
        File name inside the ``config`` directory.

    Returns
    -------
    Path
        Absolute path of an existing file.

    Raises
    ------
    ConfigError
        If the file is found in neither place.
    """
    source = Path(__file__).resolve().parents[2] / "config" / name
    if source.is_file():
        return source
    tried = [str(source)]
    try:
        from ament_index_python.packages import (  # noqa: PLC0415 - only needed when installed
            get_package_share_directory,
        )
    except ImportError:
        pass
    else:
        try:
            installed = Path(get_package_share_directory(PACKAGE_NAME)) / "config" / name
        except (LookupError, OSError, ValueError):  # not indexed, or AMENT_PREFIX_PATH unset
            tried.append(f"share/{PACKAGE_NAME}/config/{name} (package not in AMENT_PREFIX_PATH)")
        else:
            if installed.is_file():
                return installed
            tried.append(str(installed))
    msg = f"Configuration file {name!r} was not found; looked in {tried!r}."
    raise ConfigError(msg)
