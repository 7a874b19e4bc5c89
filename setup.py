"""The packages: ``axisbridge``, and the top-level ``plugins/`` and ``simulator/`` folders.

Those two are installed under the import names ``axisbridge_plugins`` and
``axisbridge_simulator`` (the design keeps them beside the package); every
subpackage is found here, so none is listed by hand, and the folders of the
live view's files are added as packages of data (``DATA_FOLDERS``).
Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

FOLDERS = {"axisbridge_plugins": "plugins", "axisbridge_simulator": "simulator"}

DATA_FOLDERS = ["axisbridge_plugins.sinks.view.static", "axisbridge_plugins.sinks.view.static.three"]
"""Folders of files, not modules (the live view's page and three.js): listed so that setuptools installs them as the
package data pyproject.toml names, not as folders it warns it would ignore."""


def packages() -> list[str]:
    found = find_packages(include=["axisbridge", "axisbridge.*"])
    for name, folder in FOLDERS.items():
        found += [name, *(f"{name}.{sub}" for sub in find_packages(folder))]
    return found + DATA_FOLDERS


setup(packages=packages(), package_dir=FOLDERS)
