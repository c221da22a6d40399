import shutil
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).parent


class BuildWithPthHook(build_py):
    """Put apple_envs.pth at the root of the build, so that the wheel installs it into site-packages itself, for
    whichever Python and platform installs it. Gymnasium 1.x has no plugin entry points; this hook registers our env
    ids whenever gymnasium is imported (see _apple_envs_autoregister.py). Editable installs do not get it."""

    def run(self) -> None:
        super().run()
        shutil.copy(HERE / "apple_envs.pth", Path(self.build_lib) / "apple_envs.pth")

setup(
    name="sb3-apple",
    version=(HERE / "apple_envs" / "version.txt").read_text(encoding="utf-8").strip(),
    description="APPLE (Active Perception Policy Learning) for Stable-Baselines3, and its active-perception benchmark",
    long_description=(HERE / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    license="MIT",
    python_requires=">=3.10",
    packages=find_packages(include=["sb3_apple", "sb3_apple.*", "apple_envs", "apple_envs.*"]),
    py_modules=["_apple_envs_autoregister"],
    package_data={"apple_envs": ["version.txt", "py.typed"], "sb3_apple": ["py.typed"]},
    cmdclass={"build_py": BuildWithPthHook},
    # The lower bounds are the versions the test suite was run with.
    install_requires=[
        "torch>=2.15",
        "stable-baselines3>=2.9.2",
        "sb3-contrib>=2.9.2",
        "gymnasium>=1.4",
        "numpy>=2.4",
        "trimesh>=5.2",
        "shapely>=2.2",  # digit strokes and the wrench as polygons
        "mapbox-earcut>=2.1",  # trimesh's triangulation when it extrudes those polygons
        "scikit-image>=0.26",  # skeletonize: digits redrawn as strokes of a chosen width
        "opencv-python-headless>=5.1",
        "tensorboard>=2.22",
        "scikit-learn>=1.9",
        "tqdm>=4.70",
        "rich>=15.0",  # with tqdm: SB3's progress bar
    ],
    extras_require={
        "test": ["pytest>=9.2", "ruff>=0.17", "matplotlib>=3.11", "imageio>=2.38", "imageio-ffmpeg>=0.8", "h5py>=3.16"],
        "hdf5": ["h5py>=3.16"],  # HAM's objects.hdf5 for MHSB
        "taxim": ["taxim[jax-cpu]>=1.4.1"],  # sensor="taxim"
        "benchmarks": ["matplotlib>=3.11"],
        "video": ["imageio>=2.38", "imageio-ffmpeg>=0.8"],
        "sweep": ["ray>=2.60"],
        "apgym": ["ap-gym>=0.7", "aiohttp>=3.9"],
    },
)
