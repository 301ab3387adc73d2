"""Packaging details pyproject.toml cannot express: the top-level prompts/, schemas/ and
data_samples/ folders ship inside the package (as annotate.prompts, annotate.schemas and
annotate.data_samples) so a non-editable install finds them; annotate.resources looks there first
and falls back to the checkout's top level."""

from setuptools import find_packages, setup

RESOURCES = {"annotate.prompts": "prompts", "annotate.schemas": "schemas", "annotate.data_samples": "data_samples"}

setup(
    py_modules=["cli"],
    packages=find_packages(include=["annotate", "annotate.*"]) + list(RESOURCES),
    package_dir=RESOURCES,
    package_data={name: ["**/*"] for name in RESOURCES},
)
