"""The installed version of jaxwind (``jaxwind.__version__``), in a module that imports nothing of
jaxwind, so that a module can name it without importing the package back."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("jaxwind")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"
