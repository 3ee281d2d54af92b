"""The checks a photograph needs after a fit: a tone curve the assumed encoding missed (a
power law fitted to the residual, and for targets read from files the candidate
encodings compared by a linearised refit), and values no real material has."""

from __future__ import annotations

import contextlib
import contextvars
import math

import numpy as np

from ._photo import LINEAR, SRGB, Encoding, Prepared, _noise_map

# A noise floor for the encoding check (linear units): model and float differences too
# small to matter, where a file's quantisation is finer (16 bit, float).
CHECK_FLOOR = 1e-4


def encoding_check(scenes, targets, free, masks, weights, prepared: Prepared, noise) -> dict | None:
    """Would the targets be explained significantly better read with another encoding?

    For each candidate (linear, srgb, gammas 1.0 to 3.0 by 0.1) the targets' values are
    re-decoded from the encoded values they were read from, and the fit is moved to them
    by one Gauss-Newton step from its result (the Jacobian there): its chi-square, the
    residual over each value's quantisation noise in that encoding, is compared with the
    assumed encoding's (with a stated `noise` added, taken through each encoding's slope).
    A drop of more than TONE_CHI2 and TONE_SHARE of the chi-square
    flags the fit, naming the encoding that fits best.

    Returns:
        {"assumed", "fits" (the best candidate), "chi2_assumed", "chi2_fits", "channels",
        "flagged", "warning"}; None where there is nothing to compare.
    """
    from ._kept import kept_call

    from ._fit import _problem
    from ._report import _jacobian

    try:
        problem, _ = _problem(scenes, targets, free, masks, weights)
    except Exception:  # noqa: BLE001  (what `fit` accepted is accepted here; a doubt skips the check)
        return None
    values = [np.asarray(p.get(problem.targets[0].scene), np.float64) for p in problem.params]
    flat = np.concatenate([v.ravel() for v in values])
    sizes = tuple(int(v.size) for v in values)
    J = np.asarray(_jacobian(problem, flat.astype(np.asarray(problem.targets[0].colour).dtype), sizes), np.float64)
    r = np.asarray(kept_call("fit-residuals", _residuals_parts, problem,
                             tuple(np.asarray(v, J.dtype) for v in values))[0], np.float64)
    rows, encoded, assumed, quanta, start = [], [], [], [], 0
    for t, source, enc in zip(problem.targets, prepared.sources, prepared.encodings):
        T = np.asarray(t.colour, np.float64).reshape(-1, 3)
        w = np.asarray(t.weight, np.float64).reshape(-1)
        n = T.shape[0]
        keep = ((w[:, None] > 0) & (T > 0) & (T < 1)).ravel()
        idx = start + np.flatnonzero(keep)
        rows.append(idx)
        encoded.append(enc.encode(T.ravel()[keep]))
        assumed.append((T.ravel()[keep], np.repeat(np.sqrt(w), 3)[keep], enc))
        quanta.append(source.quantum if source is not None else 0.5 / 255)
        start += 3 * n
    idx = np.concatenate(rows)
    if idx.size <= J.shape[1] + 10:
        return None
    Jk, rk = J[idx], r[idx]

    def chi2(candidate):
        parts_delta, parts_sigma = [], []
        for v, (T, sw, enc), q in zip(encoded, assumed, quanta):
            c = enc if candidate is None else candidate
            parts_delta.append((c.decode(v) - T) * sw)
            sigma = np.hypot(_noise_map(c, v, q), CHECK_FLOOR)
            if prepared.stated and noise:  # the stated noise is in the assumed encoding's linear units
                ratio = _noise_map(c, v, q) / np.maximum(_noise_map(enc, v, q), 1e-300)
                sigma = np.hypot(sigma, noise * ratio)
            parts_sigma.append(sigma * sw)
        delta, sigma = np.concatenate(parts_delta), np.concatenate(parts_sigma)
        a = Jk / sigma[:, None]
        b = (rk - delta) / sigma
        ata = a.T @ a
        step = np.linalg.lstsq(ata + 1e-12 * np.trace(ata) * np.eye(len(ata)), a.T @ b, rcond=None)[0]
        return float(np.sum((b - a @ step) ** 2))

    base = chi2(None)
    best, best_chi2 = None, base
    for c in _candidates():
        value = chi2(c)
        if value < best_chi2:
            best, best_chi2 = c, value
    names = sorted({str(e) for e in prepared.encodings})
    assumed_name = names[0] if len(names) == 1 else " / ".join(names)
    drop = base - best_chi2
    flagged = best is not None and drop > TONE_CHI2 and drop > TONE_SHARE * base
    out = {"assumed": assumed_name, "fits": str(best) if best is not None else assumed_name,
           "chi2_assumed": base, "chi2_fits": best_chi2, "channels": int(idx.size), "flagged": bool(flagged)}
    if flagged:
        out["warning"] = (f"{TONE_PREFIX} the targets are explained far better read as {best} than as "
                          f"{assumed_name} (chi-square {base:.4g} -> {best_chi2:.4g} over {idx.size} channels, "
                          f"after one refit step): read them with encoding {best}; a wrong encoding is absorbed "
                          "into the material and looks like one")
    return out


# -- after a fit: a tone curve, implausible values ----------------------------------------

TONE_PREFIX = "tone curve:"
# The tone-curve check flags a fit when a power law on the fitted colours lowers the sum
# of squares by more than this many noise variances (a chi-square of one degree of
# freedom: 30 is 5.5 sigma) and by at least TONE_SHARE of it (a curve that explains a
# sliver of a large misfit is not the misfit's cause).
TONE_CHI2 = 30.0
TONE_SHARE = 0.2
_EXPONENTS = np.exp(np.linspace(math.log(0.4), math.log(2.5), 81))


def _residuals_parts(problem, values):
    return (problem.residuals_natural(list(values)),)


def tone_curve(problem, values, noise: float) -> dict | None:
    """Whether a monotone tone curve explains the residual of a fit better than the noise
    allows: the fitted colours R and target colours T (the fitted pixels, uncensored
    channels) are compared as T ~ a R^p, a per target and channel, p one exponent over a
    range of 0.4 to 2.5. p = 1 is the fit itself (a gain aside); a significantly better p
    means the targets' encoding is not the one assumed (`name_encoding` names the one
    that fits).

    Returns:
        {"exponent": p, "ssr": the fit's sum of squares (per-channel gains refitted),
        "ssr_curve": with the curve, "chi2": their difference over noise^2, "flagged":
        bool}, or None where too few channels are usable.
    """
    from ._kept import kept_call

    r = np.asarray(kept_call("fit-residuals", _residuals_parts, problem, tuple(values))[0], np.float64)
    T_all, R_all, w_all, g_all, start = [], [], [], [], 0
    for i, t in enumerate(problem.targets):
        T = np.asarray(t.colour, np.float64).reshape(-1, 3)
        w = np.asarray(t.weight, np.float64).reshape(-1)
        n = T.shape[0]
        res = r[start:start + 3 * n].reshape(n, 3)
        start += 3 * n
        with np.errstate(divide="ignore", invalid="ignore"):
            R = T + res / np.sqrt(np.where(w > 0, w, 1))[:, None]
        keep = (w[:, None] > 0) & (T > 0) & (T < 1) & (R > 1e-6)
        for c in range(3):
            k = keep[:, c]
            T_all.append(T[k, c]); R_all.append(R[k, c]); w_all.append(w[k]); g_all.append(np.full(k.sum(), 3 * i + c))
    T, R, w, g = (np.concatenate(x) for x in (T_all, R_all, w_all, g_all))
    if T.size < 10:
        return None
    groups = int(g.max()) + 1
    logR = np.log(R)
    tt = np.bincount(g, w * T * T, groups)

    def ssr(p):
        x = np.exp(p * logR)
        tx, xx = np.bincount(g, w * T * x, groups), np.bincount(g, w * x * x, groups)
        return max(float(np.sum(tt - np.where(xx > 0, tx * tx / np.where(xx > 0, xx, 1), 0))), 0.0)

    base = ssr(1.0)
    curve = [ssr(p) for p in _EXPONENTS]
    i = int(np.argmin(curve))
    # Golden-section refinement between the grid's neighbours of the best exponent.
    a, b = math.log(_EXPONENTS[max(i - 1, 0)]), math.log(_EXPONENTS[min(i + 1, len(_EXPONENTS) - 1)])
    phi = (math.sqrt(5) - 1) / 2
    for _ in range(30):
        c, d = b - phi * (b - a), a + phi * (b - a)
        if ssr(math.exp(c)) < ssr(math.exp(d)):
            b = d
        else:
            a = c
    p = math.exp((a + b) / 2)
    best = min(ssr(p), curve[i])
    drop = max(base - best, 0.0)
    chi2 = drop / noise ** 2
    flagged = chi2 > TONE_CHI2 and drop > TONE_SHARE * base and abs(math.log(p)) > 0.01
    return {"exponent": p, "ssr": base, "ssr_curve": best, "chi2": chi2, "flagged": bool(flagged)}


def _candidates():
    yield LINEAR
    yield SRGB
    for g in np.round(np.arange(1.0, 3.01, 0.1), 2):
        if g == 1.0:
            continue
        yield Encoding("gamma", float(g))


def name_encoding(p: float, assumed: Encoding, targets) -> str:
    """The encoding that makes the targets' values T^(1/p) (the linear light a tone curve
    T ~ R^p means), of linear, srgb and gammas 1.2 to 3.0, over their colour values."""
    values = np.concatenate([np.asarray(t, np.float64)[..., :3].ravel() for t in targets])
    values = values[(values > 0) & (values < 1)]
    if values.size > 20000:
        values = np.quantile(values, np.linspace(0, 1, 20000))
    v = assumed.encode(values)
    z = values ** (1 / p)
    best, best_err = assumed, math.inf
    for c in _candidates():
        y = c.decode(v)
        k = float(np.dot(y, z) / max(np.dot(z, z), 1e-300))
        err = float(np.sum((y - k * z) ** 2) / max(np.sum(y * y), 1e-300))
        if err < best_err:
            best, best_err = c, err
    return str(best)


def _tone_text(tone: dict) -> str:
    assumed, fits = tone.get("assumed", "linear"), tone.get("fits")
    what = (f"the targets look encoded as {fits}, not {assumed} (read them with encoding {fits})"
            if fits and fits != assumed else
            f"the targets' tone curve is not the {assumed} one assumed (no standard encoding matches)")
    return (f"{TONE_PREFIX} the residual is explained by a tone curve, target ~ fit^{tone['exponent']:.3g} "
            f"(sum of squares {tone['ssr']:.3g} -> {tone['ssr_curve']:.3g}, {tone['chi2']:.3g} noise variances): "
            f"{what}; a wrong encoding is absorbed into the material")


_deferred: contextvars.ContextVar = contextvars.ContextVar("fitting_power_law_deferred", default=None)


@contextlib.contextmanager
def power_law_deferred():
    """Inside, the report of a fit (`fitting._report._assemble`) leaves its power-law
    check (`tone_warning`) undone and listed, for `settle` to make: `fit` of targets read
    from files runs the encoding check after it (`fitting._photo.finish`), whose finding
    replaces the power law's, which is then never needed. Yields the list."""
    token = _deferred.set([])
    try:
        yield _deferred.get()
    finally:
        _deferred.reset(token)


def deferred_checks() -> list | None:
    """The list `power_law_deferred` holds (None outside it): a report appends (where
    its tone warnings go in its warnings, the check)."""
    return _deferred.get()


def settle(result, pending: list | None) -> None:
    """Make the power-law checks `power_law_deferred` left undone for `result`, putting
    its finding and warnings where the report would have."""
    from ._interrupts import keep

    for at, check in pending or ():
        try:
            result.tone_curve, found = check()
        except KeyboardInterrupt as e:  # (as in the report it was part of: the values stay the solve's)
            keep(e)
            result.status = "interrupted"
            result.message = (f"interrupted in the tone-curve check after {result.steps} steps: the values are "
                              "the solve's, the check not made")
            break
        result.warnings[at:at] = found
    if pending:
        pending.clear()


def tone_warning(problem, values, noise: float) -> tuple[dict | None, list[str]]:
    """(`tone_curve`'s finding, with its warning if it flags the fit)."""
    tone = tone_curve(problem, values, noise)
    if tone is None or not tone["flagged"]:
        return tone, []
    tone["assumed"], tone["fits"] = "linear", name_encoding(tone["exponent"], LINEAR,
                                                             [np.asarray(t.colour) for t in problem.targets])
    return tone, [_tone_text(tone)]


def implausible(problem, values, scene) -> list[str]:
    """Warnings for fitted values no real material has: a reflectance (a material's
    ambient, diffuse or specular colour) above 1 in a channel, and an ambient light
    brighter than every light's diffuse intensity."""
    out = []
    lights_diffuse = np.asarray(scene.lights.diffuse, np.float64)[..., :3] if scene.lights is not None else None
    brightest = float(lights_diffuse.max()) if lights_diffuse is not None and lights_diffuse.size else 0.0
    for p, v in zip(problem.params, values):
        v = np.asarray(v, np.float64).ravel()
        if p.transform != "softplus" or v.size != 3:
            continue
        if p.owner != "light_model" and not p.owner.startswith("light") and p.field in ("ambient", "diffuse", "specular"):
            if v.max() > 1 + 1e-3:
                out.append(f"{p.name} = {_rgb(v)}: a reflectance above 1 in a channel reflects more light than "
                           "falls on it (a wrong encoding or exposure, a light too dim, or a term the model lacks)")
        elif p.field == "ambient" and brightest > 0 and v.max() > brightest:
            out.append(f"{p.name} = {_rgb(v)}: ambient light brighter than every light ({brightest:.3g}) is not "
                       "a plausible scene (a wrong encoding, or light the model does not have: interreflection)")
    return out


def _rgb(v) -> str:
    return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"
