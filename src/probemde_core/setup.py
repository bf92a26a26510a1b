"""ament_python / pip package of the ProbeMDE functional core (no ROS imports)."""
from setuptools import find_packages, setup

package_name = "probemde_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["weights/default/*", "weights/cpu_si/*", "weights/noise_aware/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ProbeMDE maintainers",
    maintainer_email="maintainers@probemde.org",
    description="ProbeMDE functional core: scenes, depth ensemble, planners, arm model, metrics.",
    license="Apache-2.0",
    python_requires=">=3.10",
)
