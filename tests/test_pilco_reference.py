"""The PILCO moment matching (:mod:`pmoloc.models.moments`) against pilco-matlab itself.

The fixtures in ``tests/data/pilco_matlab/`` are input/output pairs computed by pilco-matlab
(commit a0b48b7, GNU Octave 7.3.0); see ``PROVENANCE.md`` there. Each case carries
``reference_error``: pilco-matlab's own norm-wise relative error per output, measured against
an 80-bit re-evaluation. A case passes when, for every output,
``max|ours - ref| / max|ref| <= max(FLOOR, FACTOR[regime] * reference_error)`` (absolute
where ``ref`` is all zero), the fixtures' recommended check (10x in well-conditioned cases,
100x elsewhere, where float64 implementations of the same formulas differ by more).

Conventions mapped here (pilco-matlab -> this project):

* GP hyperparameters ``hyp`` ``(D+2) x E``: log lengthscales, log sf, log sn per column ->
  ``SEPosterior(lengthscales = exp(hyp[:D]).T, signal_var = exp(2 hyp[D]),
  beta = ((K + sn^2 I)^-1 Y).T, K_inv = (K + sn^2 I)^-1)``. ``gp0``'s ``(M, S, V)`` is
  :func:`gp_moments`'s ``(M, V, C)``.
* ``gSin(m, v, 1:d, e)`` is :func:`sin_moments(m, v, e)`; ``gSat(m, v, 1:d, e)`` is
  :func:`sat_moments(m, v)` (unit amplitude) scaled by ``e``: ``e M``, ``e e' S``, ``C diag(e)``.
* ``congp``'s policy (``policy.p.inputs``, ``.targets``, ``.hyp(1:D)``) is
  ``RBFPolicy.posterior([centres row-major, targets, log ell])``; ``congp``'s moments are
  :func:`gp_moments` of that posterior (its ``+1e-6`` jitter included).
* ``conCat(@congp, @gSat|@gSin)`` with amplitude ``maxU`` is :func:`squashed_moments`
  (``maxU = 1``) scaled by ``maxU``: ``maxU M``, ``maxU^2 S``, ``maxU C``.
* ``lossSat`` with ``W = diag([1 0]) / width^2``, ``z = [target; 0]`` is
  :func:`saturating_cost(m, s, target, width)`; ``dLdm``, ``dLds`` are its autograd gradients
  (``dLds`` entry-wise, unsymmetrised, as pilco-matlab returns it).
* ``propagate`` (HEAD, no policy-input noise: ``input_noise=None``): the dynamics GP's
  control column is ``u'``; the project's GP sees ``u_n = (u' + 1) / 2``, i.e. the third
  input column mapped so and its lengthscale halved.
* ``value``'s parameter vector ``unwrap(policy.p)`` = ``[log ell; log sf; log sn; centres
  column-major; targets]``; the project's ``theta`` = ``[centres row-major; targets; log ell]``.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pmoloc.controllers.pilco.value import PolicyValue, TrajectoryValue
from pmoloc.models.moments import (
    RBFPolicy,
    SEPosterior,
    gp_moments,
    propagate,
    sat_moments,
    saturating_cost,
    se_moments_batch,
    sin_moments,
    squashed_moments,
)

DATA = Path(__file__).parent / "data" / "pilco_matlab"
FLOOR = 1e-10
FACTOR = {
    "well-conditioned": 10.0,
    "ill-conditioned": 100.0,
    "soft-actuator": 100.0,
    "stress": 100.0,
}
WELL_CONDITIONED = 1e-9  # and never looser than this where pilco-matlab is accurate
#: per (family, regime): the largest difference from pilco-matlab, our largest error against
#: the 80-bit reference, pilco-matlab's own largest error (printed with ``pytest -s``)
ACHIEVED: dict[tuple[str, str], tuple[float, float, float]] = {}
_DT = torch.float64

# Cases left out because the implementation disagrees with pilco-matlab beyond the tolerance;
# remove an entry once the defect is fixed and the case passes. (None at present: the squash
# moments are finite and accurate for any variance, the policy's tiny means are kept.)
EXCLUDED: dict[str, str] = {}


@functools.cache
def _load(family: str) -> dict:
    with open(DATA / f"{family}.json") as f:
        return {c["id"]: c for c in json.load(f)["cases"]}


def cases(family: str) -> list:
    return [pytest.param(cid, id=cid) for cid in _load(family) if cid not in EXCLUDED]


def t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=_DT)


def check(case: dict, got: dict) -> None:
    """Every output in ``got`` within the case's tolerance of pilco-matlab's."""
    bad = []
    for key, value in got.items():
        ref = np.asarray(case["outputs"][key], dtype=np.float64)
        ours = np.asarray(value.detach().numpy() if torch.is_tensor(value) else value, float)
        ours = ours.reshape(ref.shape)
        scale = np.max(np.abs(ref))
        diff = np.max(np.abs(ours - ref)) / (scale if scale > 0 else 1.0)
        tol = max(FLOOR, FACTOR[case["regime"]] * case["reference_error"][key])
        if case["regime"] == "well-conditioned":
            tol = min(tol, WELL_CONDITIONED)
        if not diff <= tol:  # also catches NaN
            bad.append(f"{key}: rel. diff {diff:.3g} > tol {tol:.3g}")
        family = case["id"].split("-")[0]
        k = (family, case["regime"])
        own = ACHIEVED.get(k, (0.0, 0.0, 0.0))
        err80 = math.nan  # our own error: against the 80-bit evaluation of the same formulas
        if key in case.get("outputs_float80", {}):
            ref80 = np.asarray(case["outputs_float80"][key], dtype=np.float64).reshape(ref.shape)
            s80 = np.max(np.abs(ref80))
            err80 = float(np.max(np.abs(ours - ref80)) / (s80 if s80 > 0 else 1.0))
        ACHIEVED[k] = (
            max(own[0], float(diff)),
            max(own[1], err80) if err80 == err80 else own[1],
            max(own[2], case["reference_error"][key]),
        )
    assert not bad, f"{case['id']}: " + "; ".join(bad)


def gp_posterior(X, Y, hyp) -> SEPosterior:
    """pilco-matlab's ``gpmodel`` (inputs, targets, ``(D+2) x E`` log-hyp) as a full GP."""
    X, Y, hyp = t(X), t(Y), t(hyp)
    D = X.shape[1]
    ell = torch.exp(hyp[:D]).T  # E x D
    sf2, sn2 = torch.exp(2 * hyp[D]), torch.exp(2 * hyp[D + 1])
    A = X[None] / ell[:, None, :]  # E x n x D
    K = sf2[:, None, None] * torch.exp(-0.5 * torch.cdist(A, A) ** 2)
    K = K + sn2[:, None, None] * torch.eye(X.shape[0], dtype=_DT)
    L = torch.linalg.cholesky(K)
    K_inv = torch.cholesky_inverse(L)
    beta = torch.cholesky_solve(Y.T[:, :, None], L)[:, :, 0]
    return SEPosterior(X, beta, ell, sf2, K_inv=K_inv, noise_var=sn2)


def policy_theta(case: dict) -> torch.Tensor:
    """The project's policy vector ``[centres row-major, targets, log ell]`` of a case."""
    i = case["inputs"]
    c, w = t(i["policy_inputs"]), t(i["policy_targets"])
    return torch.cat([c.reshape(-1), w.reshape(-1), t(i["policy_hyp"])[: c.shape[1]]])


def policy_posterior(case: dict, theta: torch.Tensor | None = None) -> SEPosterior:
    nb, D = np.shape(case["inputs"]["policy_inputs"])
    return RBFPolicy(nb, D).posterior(policy_theta(case) if theta is None else theta)


def dynamics_posterior(case: dict) -> SEPosterior:
    """The dynamics GP with its control input mapped from ``u' in [-1, 1]`` to ``u_n in [0, 1]``."""
    i = case["inputs"]
    X, hyp = np.array(i["dyn_inputs"], float), np.array(i["dyn_hyp"], float)
    X[:, 2] = (X[:, 2] + 1.0) / 2.0
    hyp[2] -= math.log(2.0)
    return gp_posterior(X, i["dyn_targets"], hyp)


def to_pilco_control(M, S, C, maxU: float):
    """Moments of ``y in [-1, 1]`` (:func:`squashed_moments`) -> of ``u' = maxU y``."""
    return maxU * M, maxU**2 * S, maxU * C


# ---------------------------------------------------------------------------- families
@pytest.mark.parametrize("cid", cases("gp0"))
def test_gp0(cid: str) -> None:
    case = _load("gp0")[cid]
    i = case["inputs"]
    M, S, V = gp_moments(gp_posterior(i["X"], i["Y"], i["hyp"]), t(i["m"]), t(i["s"]))
    check(case, {"M": M, "S": S, "V": V})


@pytest.mark.parametrize("cid", cases("gp0"))
def test_gp0_batched(cid: str) -> None:
    """The receding-horizon controller's batched moments (:func:`se_moments_batch`) against
    pilco-matlab's ``gp0``: the case's input in a batch of three (itself, then the mean moved
    and the covariance halved), each row as the single-input call gives it (within the
    case's tolerance: on the ill-conditioned soft-actuator posteriors both implementations
    are ~1e-4 from the 80-bit evaluation, as pilco-matlab itself is)."""
    case = _load("gp0")[cid]
    i = case["inputs"]
    post = gp_posterior(i["X"], i["Y"], i["hyp"])
    m, s = np.asarray(i["m"], float).reshape(-1), np.asarray(i["s"], float)
    ms, Ss = np.stack([m, m + 0.1, m]), np.stack([s, s, 0.5 * s])
    X, beta = post.inputs.numpy(), post.beta.numpy()
    M, V, C = se_moments_batch(ms, Ss, X, beta, post.pre)
    check(case, {"M": M[0], "S": V[0], "V": C[0]})
    for b in (1, 2):  # the other rows as gp_moments gives them, within the case's tolerance
        single = gp_moments(post, t(ms[b]), t(Ss[b]))
        for key, ours, theirs in zip("MSV", (M[b], V[b], C[b]), single, strict=True):
            theirs = theirs.numpy()
            tol = max(FLOOR, FACTOR[case["regime"]] * case["reference_error"][key])
            scale = max(np.abs(theirs).max(), 1e-300)
            assert np.abs(ours - theirs).max() / scale <= tol, (key, b)


@pytest.mark.parametrize("cid", cases("gsin") + cases("gsat"))
def test_squash(cid: str) -> None:
    family = cid.split("-")[0]
    case = _load(family)[cid]
    i = case["inputs"]
    m, v, e = t(i["m"]), t(i["v"]), t(i["e"])
    if family == "gsin":
        M, S, C = sin_moments(m, v, e)
    else:
        M, S, C = sat_moments(m, v)
        M, S, C = e * M, e[:, None] * e[None, :] * S, C * e[None, :]
    check(case, {"M": M, "S": S, "C": C})


@pytest.mark.parametrize("cid", cases("losssat"))
def test_losssat(cid: str) -> None:
    case = _load("losssat")[cid]
    i = case["inputs"]
    m = t(i["m"]).requires_grad_(True)
    s = t(i["s"]).requires_grad_(True)
    L = saturating_cost(m, s, case["target"], case["width"])
    dLdm, dLds = torch.autograd.grad(L, (m, s))
    check(case, {"L": L, "dLdm": dLdm, "dLds": dLds})


@pytest.mark.parametrize("cid", cases("policy_congp_gsat") + cases("policy_congp_gsin"))
def test_policy(cid: str) -> None:
    family = "policy_congp_gsat" if cid.startswith("policy_congp_gsat") else "policy_congp_gsin"
    case = _load(family)[cid]
    i = case["inputs"]
    post, m, s = policy_posterior(case), t(i["m"]), t(i["s"])
    Mz, Sz, Cz = gp_moments(post, m, s)
    M, S, C = to_pilco_control(*squashed_moments(post, m, s, case["squash"]), i["maxU"][0])
    check(case, {"M": M, "S": S, "C": C, "congp_M": Mz, "congp_S": Sz, "congp_C": Cz})


@pytest.mark.parametrize("cid", cases("propagate"))
def test_propagate(cid: str) -> None:
    case = _load("propagate")[cid]
    i = case["inputs"]
    pol, m, s = policy_posterior(case), t(i["m"]), t(i["s"])
    M, S = propagate(m, s, pol, dynamics_posterior(case), case["squash"], None)
    pM, pS, pC = to_pilco_control(*squashed_moments(pol, m, s, case["squash"]), i["maxU"][0])
    check(case, {"M": M, "S": S, "policy_M": pM, "policy_S": pS, "policy_C": pC})


def _dJdp(g: torch.Tensor, nb: int, D: int) -> torch.Tensor:
    """The project's gradient ``[centres row-major, targets, log ell]`` in pilco-matlab's
    ``unwrap(policy.p)`` order (``[log ell; log sf; log sn; centres col-major; targets]``)."""
    g_c, g_w, g_ell = g[: nb * D].reshape(nb, D), g[nb * D : nb * (D + 1)], g[nb * (D + 1) :]
    return torch.cat([g_ell, torch.zeros(2, dtype=_DT), g_c.T.reshape(-1), g_w])


@pytest.mark.parametrize("cid", cases("trajectory"))
def test_trajectory(cid: str) -> None:
    """30 steps: the torch moment matching's ``Mt``, ``St``, ``Lt`` and ``J`` (autograd
    gradient), and the policy search's fused evaluation (:mod:`pilco_value`, closed-form
    gradient) against ``value.m`` (``J``, and ``J_grad``/``dJdp`` of its derivative path)."""
    case = _load("trajectory")[cid]
    i = case["inputs"]
    nb, D = np.shape(i["policy_inputs"])
    theta = policy_theta(case).requires_grad_(True)
    pol, dyn = policy_posterior(case, theta), dynamics_posterior(case)
    m, S = t(i["m0"]), t(i["S0"])
    Mt, St, Lt = [], [], []
    for _ in range(i["H"]):
        m, S = propagate(m, S, pol, dyn, case.get("squash", "gsat"), None)
        Mt.append(m)
        St.append(S)
        Lt.append(saturating_cost(m, S, case["target"], case["width"]))
    J = torch.stack(Lt).sum()
    (g,) = torch.autograd.grad(J, theta)
    got = {"Mt": torch.stack(Mt), "St": torch.stack(St), "Lt": torch.stack(Lt), "J": J}
    check(case, got | {"J_grad": J, "dJdp": _dJdp(g, nb, D)})

    engine = TrajectoryValue(dyn, i["H"], case.get("squash", "gsat"), case["width"], "linear")
    theta = policy_theta(case).requires_grad_(True)
    pol = policy_posterior(case, theta)
    m0, S0 = np.asarray(i["m0"], float), np.asarray(i["S0"], float)
    loss, J = PolicyValue.apply(
        pol.inputs, pol.beta, pol.lengthscales, engine, m0, S0, case["target"]
    )
    loss.backward()
    check(case, {"J": J, "J_grad": loss, "dJdp": _dJdp(theta.grad, nb, D)})


def test_the_grid_policy_is_pilco_matlabs() -> None:
    """``init_centres="grid"`` places the centres exactly where the fixtures' ``grid``
    policies (pilco-matlab's runs on this problem) have them, in MATLAB's order."""
    grids = [c for c in _load("trajectory").values() if c["id"].endswith("grid")]
    assert grids
    for case in grids:
        ref = np.asarray(case["inputs"]["policy_inputs"])
        theta = RBFPolicy(*ref.shape).initial(0, 0.15, "grid")
        centres, _, log_ell = RBFPolicy(*ref.shape).unpack(theta)
        assert np.abs(centres.numpy() - ref).max() <= 1e-15
        assert np.allclose(log_ell.numpy(), case["inputs"]["policy_hyp"][:2], rtol=0, atol=1e-15)


def test_no_stress_case_gives_nan() -> None:
    """Every stress case of every family is finite here (pilco-matlab's are)."""
    stress = [
        (f, c)
        for f in ("gsin", "gsat", "policy_congp_gsat", "policy_congp_gsin", "losssat", "propagate")
        for c in _load(f).values()
        if c["regime"] == "stress"
    ]
    assert len(stress) >= 15
    for family, case in stress:
        i = case["inputs"]
        if family in ("gsin", "gsat"):
            out = (
                sin_moments(t(i["m"]), t(i["v"]), t(i["e"]))
                if family == "gsin"
                else sat_moments(t(i["m"]), t(i["v"]))
            )
        elif family == "losssat":
            out = (saturating_cost(t(i["m"]), t(i["s"]), case["target"], case["width"]),)
        elif family == "propagate":
            out = propagate(
                t(i["m"]),
                t(i["s"]),
                policy_posterior(case),
                dynamics_posterior(case),
                case["squash"],
                None,
            )
        else:
            out = squashed_moments(policy_posterior(case), t(i["m"]), t(i["s"]), case["squash"])
        assert all(bool(torch.isfinite(o).all()) for o in out), case["id"]


def test_zz_report_achieved_agreement() -> None:
    """Print, per family and regime, the largest relative difference from pilco-matlab,
    our own error (against the 80-bit reference) and pilco-matlab's (``pytest -s``)."""
    print(f"\n{'family':18s} {'regime':17s} {'vs pilco':>9s} {'ours':>9s} {'pilco':>9s}")
    for (family, regime), (diff, ours, theirs) in sorted(ACHIEVED.items()):
        print(f"{family:18s} {regime:17s} {diff:9.1e} {ours:9.1e} {theirs:9.1e}")
