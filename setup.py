"""Maps the design card's top-level folders onto subpackages of one distribution.

`deploy/`, `mocap/`, `consensus/` and `policy/` import as `cfswarm.deploy`, ... so that nothing installs
a top-level module under those names (PyPI has unrelated distributions called so). Everything else
about the distribution is in pyproject.toml.
"""

from setuptools import find_packages, setup

FOLDERS = {
    "cfswarm": "cfswarm",
    "cfswarm.deploy": "deploy",
    "cfswarm.mocap": "mocap",
    "cfswarm.consensus": "consensus",
    "cfswarm.policy": "policy",
}

packages = []
for name, folder in FOLDERS.items():
    packages.append(name)
    packages += [f"{name}.{sub}" for sub in find_packages(folder)]

setup(
    packages=packages,
    package_dir=FOLDERS,
    package_data={"": ["*.toml", "*.json", "*.pt", "*.onnx", "*.csv", "*.png", "*.md"]},
)
