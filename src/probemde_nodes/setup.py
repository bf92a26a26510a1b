"""ament_python / pip package of the ProbeMDE ROS 2 nodes and the `probemde` CLI."""
from glob import glob

from setuptools import find_packages, setup

package_name = "probemde_nodes"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ProbeMDE maintainers",
    maintainer_email="maintainers@probemde.org",
    description="ProbeMDE ROS 2 nodes, session launcher and CLI.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "probemde = probemde_nodes.cli:main",
            "scene_publisher = probemde_nodes.nodes.scene_publisher:main",
            "mde_server = probemde_nodes.nodes.mde_server:main",
            "probe_planner = probemde_nodes.nodes.probe_planner:main",
            "arm_driver = probemde_nodes.nodes.arm_driver:main",
            "crtk_arm_driver = probemde_nodes.nodes.crtk_arm_driver:main",
            "sim_crtk_arm = probemde_nodes.nodes.sim_crtk_arm:main",
            "session_recorder = probemde_nodes.nodes.session_recorder:main",
            "foxglove_view = probemde_nodes.nodes.foxglove_view:main",
        ],
    },
)
