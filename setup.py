"""Maps the top-level stage folders onto the ``hoicap.<stage>`` subpackages.

Everything else lives in pyproject.toml; only the package list is computed here,
so that new subfolders of a stage are picked up without editing a list.
"""

from setuptools import find_packages, setup

STAGES = ("capture", "reconstruct", "condition", "generate", "evaluate", "batch")

packages = find_packages(include=["hoicap", "hoicap.*"])
package_dir = {"hoicap": "hoicap"}
for stage in STAGES:
    package_dir[f"hoicap.{stage}"] = stage
    packages += [f"hoicap.{name}" for name in find_packages(include=[stage, f"{stage}.*"])]

setup(packages=packages, package_dir=package_dir)
