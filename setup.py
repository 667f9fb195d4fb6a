"""Maps the top-level stage folders (and the pipeline that chains them) onto ``hoicap.<folder>`` subpackages.

Everything else lives in pyproject.toml; only the package list is computed here,
so that new subfolders of a stage are picked up without editing a list.
"""

from setuptools import find_packages, setup

STAGES = ("capture", "reconstruct", "condition", "generate", "evaluate")
#: top-level folders installed as ``hoicap.<name>``: the stages, then the pipeline and the batch runner on it
FOLDERS = (*STAGES, "pipeline", "batch")

packages = find_packages(include=["hoicap", "hoicap.*"])
package_dir = {"hoicap": "hoicap"}
for folder in FOLDERS:
    package_dir[f"hoicap.{folder}"] = folder
    packages += [f"hoicap.{name}" for name in find_packages(include=[folder, f"{folder}.*"])]

setup(packages=packages, package_dir=package_dir)
