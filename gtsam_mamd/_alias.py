"""The standalone packages ``factors`` and ``retrieval`` under names no user module can shadow.

A user's own ``factors.py`` (or ``retrieval.py``) next to their script comes first on
``sys.path`` and hides our top-level package. ``gtsam_mamd.factors`` and ``gtsam_mamd.retrieval``
are the same packages: the very module objects when the top-level import finds ours, or a copy
loaded from our installation directory when it is shadowed (the packages use relative imports,
so they load under any name). ``factors`` is the distribution gtsam-dense-factors: found beside
``gtsam_mamd`` (a wheel install, the repository), else through that distribution's metadata.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from urllib.parse import unquote, urlparse

#: Packages that are distributions of their own, by import name.
DISTRIBUTIONS = {"factors": "gtsam-dense-factors"}


def _is_ours(module_file, init: Path) -> bool:
    return module_file is not None and Path(module_file).resolve() == init


def package_dir(name: str) -> Path:
    """The folder of our package ``name``: beside ``gtsam_mamd``, or where its distribution put
    it (a wheel's files, or the source folder of an editable install)."""
    beside = Path(__file__).resolve().parent.parent / name
    if (beside / "__init__.py").is_file() or name not in DISTRIBUTIONS:
        return beside
    try:
        dist = importlib.metadata.distribution(DISTRIBUTIONS[name])
    except importlib.metadata.PackageNotFoundError:
        return beside
    installed = Path(dist.locate_file(f"{name}/__init__.py"))
    if installed.is_file():
        return installed.resolve().parent
    url = json.loads(dist.read_text("direct_url.json") or "{}").get("url", "")
    if url.startswith("file://"):
        return Path(unquote(urlparse(url).path)).resolve()
    return beside


def expose(alias: str, name: str) -> ModuleType:
    """Our package ``name`` (see :func:`package_dir`), registered as ``alias``."""
    pkg_dir = package_dir(name)
    init = pkg_dir / "__init__.py"
    module = sys.modules.get(name)
    if module is None:
        spec = importlib.util.find_spec(name)
        if spec is not None and _is_ours(spec.origin, init):
            module = importlib.import_module(name)
    elif not _is_ours(getattr(module, "__file__", None), init):
        module = None
    if module is not None:
        sys.modules[alias] = module
        for key, sub in list(sys.modules.items()):
            if key.startswith(name + "."):
                sys.modules.setdefault(alias + key[len(name):], sub)
        return module
    spec = importlib.util.spec_from_file_location(alias, init, submodule_search_locations=[str(pkg_dir)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[alias] = module
    spec.loader.exec_module(module)
    return module
