"""The one table of NR control laws: name, description, model-file keys, commands and builder.

    build_law(model, "dnrc")                    -> Law (I-CBF as the model file says)
    build_law(model, "koopman", command="verify")
    require_law(model, None, "sweep")           -> the model's law name, or LawError

The vocabulary (names, titles, descriptions, accepted ``[controller]`` keys,
supporting commands) is :data:`flatnr.core.lawnames.LAW_NAMES`, pure data the
loader validates model files against; this module attaches one builder to
each name (:data:`REGISTRY`) and refuses to import when the two disagree
(:func:`agreement_problems`).  A builder is
``build(model, transform, operating_point, horizon) -> Law`` without I-CBF;
:func:`build_law` adds it.

Builders: ``dnrc``, ``snrc``, ``predictor``, ``predictor_ff`` and
``linearised`` are :func:`flatnr.control.laws.law_from_model` (``linearised``
at the given operating point, default an equilibrium of the model or its
straight-line start); ``koopman`` fits :func:`flatnr.control.koopman.fit_edmd`
with its defaults and ``dt_data = T / 4`` (so the lifted predictor spans
exactly ``T``) and builds :func:`flatnr.control.koopman.koopman_law`.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache

from flatnr.control.koopman import fit_edmd, koopman_law
from flatnr.control.laws import LAWS as MODEL_BASED, Law, law_from_model, with_icbf
from flatnr.core.errors import FlatnrError
from flatnr.core.lawnames import LAW_NAMES, LawName, command_problem, law_name
from flatnr.core.model import Model
from flatnr.core.plant import find_equilibrium, reference_start

__all__ = ["LawEntry", "LawError", "REGISTRY", "KOOPMAN_STEPS", "agreement_problems", "build_law", "build_koopman",
           "default_operating_point", "law_entry", "require_law"]

#: data steps of the koopman law's predictor over its horizon (``dt_data = T / KOOPMAN_STEPS``)
KOOPMAN_STEPS = 4

Builder = Callable[..., Law]


class LawError(FlatnrError, ValueError):
    """A law that cannot be built, or that a command does not take (names the file and the key)."""


@dataclass(frozen=True)
class LawEntry:
    """One law: the vocabulary entry of :mod:`flatnr.core.lawnames` and its builder.

    Attributes
    ----------
    name, title, description : str
    keys : tuple of str
        ``[controller]`` keys beyond ``law, horizon, alpha, dt`` that configure it.
    commands : tuple of str
        The commands that take it.
    limitation : str
        Why the other commands do not.
    build : callable
        ``(model, transform=None, operating_point=None, horizon=None) -> Law``, no I-CBF.
    """

    name: str
    title: str
    description: str
    keys: tuple[str, ...]
    commands: tuple[str, ...]
    limitation: str
    build: Builder

    @property
    def model_file(self) -> bool:
        """True when a model file may name the law (every command takes it)."""
        return self.vocabulary.model_file

    @property
    def vocabulary(self) -> LawName:
        """The pure-data entry of :mod:`flatnr.core.lawnames`."""
        return LawName(self.name, self.title, self.description, self.keys, self.commands, self.limitation)

    def supports(self, command: str) -> bool:
        """True when ``command`` takes the law."""
        return command in self.commands


def _model_based(kind: str) -> Builder:
    """The builder of a law :func:`law_from_model` builds from the model alone."""
    def build(model: Model, transform=None, operating_point=None, horizon=None) -> Law:
        point = operating_point
        if kind == "linearised" and point is None:
            point = default_operating_point(model)
        return law_from_model(model, kind, transform=transform, operating_point=point, icbf=False,
                              horizon=horizon)

    build.__name__ = f"build_{kind}"
    return build


def default_operating_point(model: Model):
    """An equilibrium in the region if there is one, else the model's straight-line start ``(x0, u0)``."""
    eq = find_equilibrium(model)
    return eq if eq is not None else reference_start(model)


@lru_cache(maxsize=8)
def _edmd(model: Model, dt_data: float):
    return fit_edmd(model, dt_data=dt_data)


def build_koopman(model: Model, transform=None, operating_point=None, horizon=None) -> Law:
    """The koopman law over ``horizon`` (default the model's): EDMD fit with ``dt_data = T / 4``."""
    T = float(model.controller.horizon if horizon is None else horizon)
    return koopman_law(model, _edmd(model, T / KOOPMAN_STEPS), horizon=T)


_BUILDERS: Mapping[str, Builder] = {**{k: _model_based(k) for k in MODEL_BASED}, "koopman": build_koopman}


def agreement_problems(vocabulary=LAW_NAMES, builders: Mapping[str, Builder] = _BUILDERS,
                       model_based=MODEL_BASED) -> list[str]:
    """Disagreements between the vocabulary, the builders and :data:`flatnr.control.laws.LAWS` (empty: none).

    Parameters
    ----------
    vocabulary : sequence of LawName
    builders : mapping of str to callable
    model_based : sequence of str
        The names :func:`law_from_model` builds.

    Returns
    -------
    list of str
    """
    names = [e.name for e in vocabulary]
    out = [f"law {n!r} has no builder" for n in names if n not in builders]
    out += [f"builder {n!r} names no law of flatnr.core.lawnames" for n in builders if n not in names]
    out += [f"law_from_model builds {n!r}, which flatnr.core.lawnames does not name" for n in model_based
            if n not in names]
    out += [f"law {n!r} is listed twice" for n in sorted(set(names)) if names.count(n) > 1]
    return out


if agreement_problems():     # pragma: no cover - tests/test_registry.py shows the check can fail
    raise ImportError("flatnr.control.registry: " + "; ".join(agreement_problems()))

#: every law, in the order of :data:`flatnr.core.lawnames.LAW_NAMES`
REGISTRY: tuple[LawEntry, ...] = tuple(
    LawEntry(e.name, e.title, e.description, e.keys, e.commands, e.limitation, _BUILDERS[e.name]) for e in LAW_NAMES)


def law_entry(name: str) -> LawEntry:
    """The entry of ``name`` (ValueError listing every name when there is none)."""
    law_name(name)
    return next(e for e in REGISTRY if e.name == name)


def require_law(model: Model, name: str | None, command: str) -> str:
    """``name`` (default the model's law) when ``command`` takes it; :class:`LawError` otherwise."""
    name = name or model.controller.law
    problem = command_problem(name, command)
    if problem:
        raise LawError(f"{model.source}: controller.law / --law: {problem}")
    return name


def build_law(model: Model, name: str | None = None, *, transform=None, operating_point=None,
              horizon: float | None = None, icbf: bool | None = None, command: str | None = None) -> Law:
    """Build law ``name`` (default the model's ``[controller]`` law) for ``model``.

    Parameters
    ----------
    model : Model
    name : str, optional
        A name of :data:`REGISTRY`.
    transform : FlatTransform, optional
        Reused by the flat laws (derived when not given).
    operating_point : (x0, u0), optional
        The linearisation point of ``linearised`` (default :func:`default_operating_point`).
    horizon : float, optional
        The fixed horizon of ``linearised`` and ``koopman`` (default the model's);
        the other laws take ``T`` at run time.
    icbf : bool, optional
        Wrap in :func:`flatnr.control.laws.with_icbf` (default: when the model file gives ``icbf``).
    command : str, optional
        Refuse a law this command (one of :data:`flatnr.core.lawnames.COMMANDS`) does not take.

    Returns
    -------
    Law

    Raises
    ------
    LawError
        An unknown name, a law ``command`` does not take, or one the model cannot
        serve (e.g. a flat law on a model that is not flat); the message names the file.
    """
    name = require_law(model, name, command) if command else (name or model.controller.law)
    try:
        entry = law_entry(name)
        law = entry.build(model, transform=transform, operating_point=operating_point, horizon=horizon)
    except LawError:
        raise
    except ValueError as exc:
        raise LawError(f"{model.source}: controller.law / --law: {exc}") from None
    gamma = model.controller.icbf_gamma
    if icbf is None:
        icbf = gamma is not None
    return with_icbf(law, gamma if gamma is not None else 1.0) if icbf else law
