"""setuptools' entry point; the whole configuration is in pyproject.toml.

One thing only happens here. An editable install (`make setup`: pip install -e) of a project whose
package-dir maps folders to other names (training/ -> lisan_deploy.training, ...) is served by a
meta path finder, and setuptools then prints an "Editable installation." notice as a warning, about
folders in the working directory that share the package's name. It is information, not a problem
(setuptools.warnings.InformationOnly: "the only thing that might work is a warning, although it is
not the most appropriate tool"), so this build leaves it out; every other warning still shows, so
that a clean install stays a quiet one (tests/test_packaging.py).
"""

import warnings

from setuptools import setup
from setuptools.warnings import InformationOnly

warnings.filterwarnings("ignore", message="Editable installation", category=InformationOnly)
setup()
