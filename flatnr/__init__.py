"""flatnr: a workbench for Newton-Raphson tracking controllers.

    model = flatnr.load_model("models/unicycle.toml")     # or flatnr.build_model(...)
    transform = flatnr.derive_transform(model)              # x = phi(flag), u = psi(flag), certified
"""
__version__ = "0.1.0"

from .errors import DerivationTimeout, ExpressionError, FlatnrError, ModelError  # noqa: E402
from .loader import build_model, load_model, model_from_dict  # noqa: E402
from .model import Model  # noqa: E402


def derive_transform(model, timeout=60.0, **kwargs):
    """Derive and certify the endogenous transformation (see flatnr.flatness.derive_transform)."""
    from .flatness import derive_transform as _derive

    return _derive(model, timeout=timeout, **kwargs)


__all__ = ["__version__", "load_model", "build_model", "model_from_dict", "derive_transform", "Model",
           "FlatnrError", "ModelError", "ExpressionError", "DerivationTimeout"]
