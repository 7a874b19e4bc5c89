"""The packages: ``axisbridge``, and the top-level ``plugins/`` and ``simulator/`` folders.

Those two are installed under the import names ``axisbridge_plugins`` and
``axisbridge_simulator`` (the design keeps them beside the package); every
subpackage is found here, so none is listed by hand. Everything else is in
pyproject.toml.
"""

from setuptools import find_packages, setup

FOLDERS = {"axisbridge_plugins": "plugins", "axisbridge_simulator": "simulator"}


def packages() -> list[str]:
    found = find_packages(include=["axisbridge", "axisbridge.*"])
    for name, folder in FOLDERS.items():
        found += [name, *(f"{name}.{sub}" for sub in find_packages(folder))]
    return found


setup(packages=packages(), package_dir=FOLDERS)
