"""ament_python / pip package of the ProbeMDE functional core (no ROS imports)."""
from pathlib import Path

from setuptools import find_packages, setup

package_name = "probemde_core"
# config/ and urdf/ here are links to the repository root's, which the checkout's tools share


def share_files(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing <folder>/** under share/probemde_core/<folder>/ (where config_dir finds it)."""
    out: dict[str, list[str]] = {}
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file():
            sub = path.parent.as_posix()
            out.setdefault(f"share/{package_name}/{sub}", []).append(str(path))
    return sorted(out.items())


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["weights/standard/*", "weights/standard_noise/*", "weights/cpu/*",
                                 "weights/cpu_si/*", "weights/noise_aware/*", "sim/meshes/*.ply"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        *share_files("config"),
        *share_files("urdf"),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ProbeMDE maintainers",
    maintainer_email="maintainers@probemde.org",
    description="ProbeMDE functional core: scenes, depth ensemble, planners, arm model, metrics.",
    license="Apache-2.0",
    python_requires=">=3.10",
)
