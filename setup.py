"""Installs the top-level ``kernels/`` folder as ``foam_warp.kernels`` (docs/design.md#principles)."""
from setuptools import find_packages, setup

packages = [p for p in find_packages(include=["foam_warp", "foam_warp.*"])]
setup(
    packages=packages + ["foam_warp.kernels"],
    package_dir={"foam_warp.kernels": "kernels"},
    package_data={"foam_warp": ["denoise/weights/*.pt", "denoise/weights/*.md"]},
)
