"""Build script of the flexarm_ros ament_python package (``colcon build`` or ``pip install``)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "flexarm_ros"

# One executable per node: node name = executable name = module name (demo_nodes_py layout).
NODES = [
    "drive_bridge",
    "excitation",
    "frf_estimator",
    "plant_sim",
    "recorder",
    "tuner",
    "velocity_controller",
]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    package_data={package_name: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.eds")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexarm_ros developers",
    maintainer_email="flexarm@example.com",
    description="Flexible-arm motion stage: models, identification, robust PI tuning as ROS 2 nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{node} = {package_name}.nodes.{node}:main" for node in NODES]
        + ["flexarm = flexarm_ros.cli.main:main"],
    },
)
