"""A known camera (an OAK's factory calibration) as the refinement's prior on ``K`` and
distortion: :func:`apply_factory_prior`.

The prior is Gaussian, independent per parameter: ``left.fx``, ``right.k1``, ... with
the 1-sigma of :attr:`solver.factory_prior.FactoryRig.sigma` (its value the factory's).
With the free fit's estimate ``a`` (1-sigma ``s``) and the prior ``p`` (1-sigma ``q``)
the linearised posterior is the inverse-variance mean (Gauss-Markov; Koch 1999,
§3.4.3)::

    value = (a / s^2 + p / q^2) / (1 / s^2 + 1 / q^2),   sigma = (1 / s^2 + 1 / q^2)^-1/2

and ``q = 0`` holds the parameter at the prior (``fixed``). The hand-eye, the
right-from-left pose, the scene and the robot-pose corrections are then fitted again
with every intrinsic held at its posterior value: for a prior on the intrinsics alone
that is the joint maximum a posteriori to first order (the prior does not depend on
them, so their optimum given ``K`` is the likelihood's). Their 1-sigma are those of
that fit, conditional on ``K``; the intrinsics carry the posterior 1-sigma, their
status ``prior`` (or ``fixed``) in the result's ``prior`` list. Every result that
started from a factory calibration also carries its comparison with it
(:func:`factory_comparison`, ``diagnostics.factory_comparison``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from solver.camera_model import DIST_TERMS
from solver.documents.result import ResultError, decode_result
from solver.factory_prior import FactoryRig, rig_differences
from solver.refine.model import BAModel, BAState, CameraSpec, CameraState
from solver.refine.optimiser import BAOutcome, full_state
from solver.refine.uncertainty import estimate_uncertainty

K_ENTRIES = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}
"""The camera matrix entries a prior may hold, by name."""


def fuse(estimate: float, sigma: float, prior: float, prior_sigma: float) -> tuple[float, float]:
    """The inverse-variance mean of an estimate and a prior, and its 1-sigma (module text);
    ``prior_sigma == 0`` gives the prior exactly, a non-finite ``sigma`` (no estimate)
    the prior alone, ``sigma == 0`` (an exact estimate) the estimate."""
    if prior_sigma == 0 or not np.isfinite(sigma):
        return prior, prior_sigma
    if sigma == 0:
        return estimate, 0.0
    wa, wp = 1.0 / sigma**2, 1.0 / prior_sigma**2
    return (wa * estimate + wp * prior) / (wa + wp), float(np.sqrt(1.0 / (wa + wp)))


def _posterior_camera(
    cam: CameraState, rig: FactoryRig, side: str, std: Any, prefix: str
) -> tuple[CameraState, dict[str, float], list[str]]:
    """One camera at its posterior values; the 1-sigma of every intrinsic (posterior, or
    the free fit's where there is no prior) and the names with a prior."""
    K, dist = cam.K.copy(), cam.dist.copy()
    factory = rig.cameras[side]
    sigmas: dict[str, float] = {}
    given: list[str] = []
    for name, (i, j) in K_ENTRIES.items():
        q = rig.sigma.get(f"{side}.{name}")
        sigmas[name] = std(prefix + name)
        if q is not None:
            K[i, j], sigmas[name] = fuse(K[i, j], sigmas[name], factory.K[i, j], q)
            given.append(name)
    for k, name in enumerate(DIST_TERMS):
        q = rig.sigma.get(f"{side}.{name}")
        sigmas[name] = std(prefix + name)
        if q is not None and k < dist.size:
            theirs = float(factory.dist[k]) if k < factory.dist.size else 0.0
            dist[k], sigmas[name] = fuse(dist[k], sigmas[name], theirs, q)
            given.append(name)
    return CameraState(K, dist), sigmas, given


def prior_state(
    outcome: BAOutcome, rig: FactoryRig
) -> tuple[BAState, dict[str, tuple[dict[str, float], list[str]]]]:
    """The free fit's state with every camera's intrinsics at their posterior values,
    and by camera (``left``, ``right``) the 1-sigma of each intrinsic and the names
    with a prior."""
    unc = estimate_uncertainty(outcome)

    def std(name: str) -> float:
        return unc.std(name) if name in unc.names else float("nan")

    state = full_state(outcome)
    left, *s_left = _posterior_camera(state.camera, rig, "left", std, "")
    sigmas = {"left": (s_left[0], s_left[1])}
    right = state.right
    if right is not None and "right" in rig.cameras:
        right, *s_right = _posterior_camera(right, rig, "right", std, "right.")
        sigmas["right"] = (s_right[0], s_right[1])
    return replace(state, camera=left, right=right), sigmas


def held_model(model: BAModel) -> BAModel:
    """``model`` with every camera's intrinsics held (the re-fit of the module text)."""

    def held(spec: CameraSpec) -> CameraSpec:
        return replace(spec, fixed_intrinsics=True, dist_terms=())

    return replace(
        model, left=held(model.left), right=None if model.right is None else held(model.right)
    )


def mark_prior(
    result: dict[str, Any],
    free_model: BAModel,
    sigmas: dict[str, tuple[dict[str, float], list[str]]],
) -> None:
    """Put the 1-sigma and the statuses in the result's intrinsics: ``estimated`` the free
    fit's names without a prior (their free 1-sigma), ``prior`` those with a prior (the
    posterior 1-sigma), ``fixed_at_prior`` those held at it (1-sigma 0)."""
    intr = result.get("intrinsics")
    if not isinstance(intr, dict):
        return
    for side, spec in (("left", free_model.left), ("right", free_model.right)):
        cam = intr if side == "left" else intr.get("right")
        if not isinstance(cam, dict) or spec is None or side not in sigmas:
            continue
        sigma, given = sigmas[side]
        free = spec.intrinsic_names() + list(spec.dist_terms)
        cam["estimated"] = [n for n in free if n not in given]
        cam["prior"] = sorted(n for n in given if sigma[n] > 0)
        cam["fixed_at_prior"] = sorted(n for n in given if sigma[n] == 0)
        unc = cam.setdefault("uncertainty", {})
        dist_unc = unc.setdefault("dist", {})
        for name in [*free, *given]:
            value = sigma.get(name)
            value = None if value is None or not np.isfinite(value) else float(value)
            if name in K_ENTRIES:
                unc[name] = value
            elif name in DIST_TERMS:
                dist_unc[name] = value


def factory_comparison(result: dict[str, Any], rig: FactoryRig) -> list[dict[str, Any]] | None:
    """Each parameter of an ``ok`` result against the factory values it started from
    (:func:`solver.factory_prior.rig_differences`: difference and significance; a
    parameter held by the prior is not an independent check of it)."""
    try:
        est = decode_result(result)
    except ResultError:
        return None
    if est.verdict != "ok":
        return None
    return [row.to_document() for row in rig_differences(est, rig)]
