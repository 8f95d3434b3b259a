"""One import namespace over the repository's source folders.

The repository keeps the design's folders (bench/, canbus/, controllers/, dbc/,
firmware_model/) at its root; installed, each is a subpackage of ``skidbench``
(``skidbench.bench``, ...), so the project owns one top-level import name. Every
package under those folders is found by setuptools; the rest of the metadata is in
pyproject.toml.
"""

from setuptools import find_packages, setup

SOURCE_FOLDERS = ("bench", "canbus", "controllers", "dbc", "firmware_model")

packages = ["skidbench", *(f"skidbench.{folder}" for folder in SOURCE_FOLDERS),
            *(f"skidbench.{folder}.{sub}" for folder in SOURCE_FOLDERS
              for sub in find_packages(folder))]
setup(packages=packages,
      package_dir={"skidbench": "skidbench",
                   **{f"skidbench.{folder}": folder for folder in SOURCE_FOLDERS}})
