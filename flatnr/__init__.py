"""flatnr: a workbench for Newton-Raphson tracking controllers.

    model = flatnr.load_model("models/unicycle.toml")     # or flatnr.build_model(...)
    transform = flatnr.derive_transform(model)              # x = phi(flag), u = psi(flag), certified

The package is layered (lowest first): :mod:`flatnr.core` (model, parser,
numeric plant), :mod:`flatnr.stability` and :mod:`flatnr.flat` and
:mod:`flatnr.reference`, :mod:`flatnr.control` (the laws), :mod:`flatnr.sim`
(the sampled loop), :mod:`flatnr.analysis`, :mod:`flatnr.artifacts` and
:mod:`flatnr.interop`, :mod:`flatnr.studies`, then the CLI. The names below
are imported on first use, so that ``import flatnr`` (and ``flatnr --help``)
does not pay for sympy and CasADi.
"""
from __future__ import annotations

from importlib import import_module

from flatnr.core.version import __version__

#: public name -> module that defines it
_EXPORTS = {
    "load_model": "flatnr.core.loader", "build_model": "flatnr.core.loader",
    "model_from_dict": "flatnr.core.loader", "Model": "flatnr.core.model",
    "Plant": "flatnr.core.plant", "plant_of": "flatnr.core.plant",
    "FlatnrError": "flatnr.core.errors", "ModelError": "flatnr.core.errors",
    "ExpressionError": "flatnr.core.errors", "DerivationTimeout": "flatnr.core.errors",
    "derive_transform": "flatnr.flat.derive", "FlatTransform": "flatnr.flat.transform",
    "to_flatsys": "flatnr.interop.flatsys",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'flatnr' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)


def _register_notebook_display() -> None:
    """Inside a running IPython (Jupyter), models, transforms, reports and verifications display as HTML."""
    import sys

    ipython = sys.modules.get("IPython")
    if ipython is None or getattr(ipython, "get_ipython", lambda: None)() is None:
        return
    from flatnr.artifacts.notebook import register

    register()


_register_notebook_display()
