"""`free="auto"`: the smallest lighting model the images support.

Forward selection by the Bayesian information criterion, with the noise level as a
floor on the variance:

    BIC = n log(max(SSR / n, noise^2)) + k log(n)

n residuals (pixel channels), k free scalars, noise = max(noise, NOISE_FLOOR). Without
the floor a noise-free synthetic image would reward every extra parameter that shaves
float rounding off the residual; with it, a model that already explains the images to
their noise level gains nothing from another term, and k log(n) decides against it.

Stages: start from the diffuse colour alone, every other term held at the scene's values
(the user's statement of what is known: a specular colour, the lamp's attenuation, the
ambient light); then, while freeing a term lowers the BIC by more than MIN_BIC_DROP (10:
"very strong" evidence on Kass and Raftery's scale), free the one that lowers it most.
The terms: specular (k_s and shininess), attenuation (k1, k2 of every positional light),
ambient (k_a); only those the scene can have. A term that is not freed keeps the scene's
value in the result; to test whether a term is needed at all, give it its "off" value in
the scene (k_s 0, attenuation 1, 0, 0) and let the selection decide whether to free it.
"""

from __future__ import annotations

import math

import equinox as eqx

import jaxphong as jp

MIN_BIC_DROP = 10.0
TERMS = {"specular": "ks,shininess", "attenuation": "attenuation", "ambient": "ka"}


def bic(result, n_free: int, noise: float) -> float:
    n = result.n_residuals
    ssr = result.rmse ** 2 * n
    return n * math.log(max(ssr / n, noise ** 2)) + n_free * math.log(n)


class _Interrupted(Exception):
    """A stage's fit was interrupted; carries its result."""

    def __init__(self, result):
        super().__init__()
        self.result = result


def select_model(scenes, targets, *, noise=None, **fit_kwargs):
    """Fit with the smallest model the images support; see the module docstring.

    Args:
        scenes, targets: as for `fitting.fit`; the scenes' values are the initial guesses
            of every term, and the fixed values of each term not selected.
        noise: the images' noise level (default NOISE_FLOOR).
        fit_kwargs: passed on to `fitting.fit` (solver, max_steps, masks, starts, ...).

    Returns:
        The `FitResult` of the selected model, its `selection` listing every model tried:
        {"free", "terms", "bic", "rmse", "status", "selected"}, and a closing entry saying
        which terms were kept and why the rest were not. An interrupt (KeyboardInterrupt
        in any stage's fit) ends the selection: the result is that stage's, "interrupted".
    """
    from ._checks import NOISE_FLOOR, check_max_steps, check_noise
    from ._fit import fit
    from ._params import ParameterError, resolve

    noise = check_noise(noise)
    if "max_steps" in fit_kwargs:  # refused before the first stage compiles anything
        fit_kwargs["max_steps"] = check_max_steps(fit_kwargs["max_steps"])
    if isinstance(scenes, jp.Scene):
        scenes, targets = [scenes], [targets]
    level = max(noise or 0.0, NOISE_FLOOR)
    available = []
    for term, names in TERMS.items():
        try:
            resolve(names, scenes[0])
            available.append(term)
        except ParameterError:
            pass  # e.g. no positional light: attenuation is not a term of this scene
    originals = list(scenes)

    def run(terms, start):
        free = ",".join(["kd"] + [TERMS[t] for t in terms])
        r = fit(start, targets, free, noise=noise, **fit_kwargs)
        if r.status == "interrupted":
            raise _Interrupted(r)  # the user's Ctrl-C ends the selection, not one stage
        k = sum(len(p.components) for p in resolve(free, start[0]))
        return free, r, bic(r, k, level)

    try:
        return _select(run, originals, available, level)
    except _Interrupted as stop:
        stop.result.message += " (during model selection)"
        return stop.result


def _entry(free, terms, result, bic_value, selected) -> dict:
    """One model tried, as `result.selection` lists it (with how many starts reached the
    best values, when each model was fitted from several)."""
    entry = {"free": free, "terms": terms, "bic": bic_value, "rmse": result.rmse, "status": result.status,
             "selected": selected}
    if result.starts > 1:
        entry["starts_agreeing"] = result.starts_agreeing
    return entry


def _select(run, originals, available, level):
    kept: list[str] = []
    free, best, best_bic = run(kept, originals)
    log = [_entry(free, ["diffuse"], best, best_bic, True)]
    while True:
        remaining = [t for t in available if t not in kept]
        trials = []
        for term in remaining:
            # Start the new term from the user's guess, the others from the best fit so far.
            start = _restore(best.scenes, originals, term)
            trials.append((term, *run(kept + [term], start)))
        for term, f, r, b in trials:
            log.append(_entry(f, ["diffuse"] + kept + [term], r, b, False))
        good = [t for t in trials if t[2].status == "converged" or t[2].rmse < best.rmse]
        if not good:
            break
        term, f, r, b = min(good, key=lambda t: t[3])
        if best_bic - b <= MIN_BIC_DROP:
            break
        kept.append(term)
        free, best, best_bic = f, r, b
        log[-len(trials) + [t[0] for t in trials].index(term)]["selected"] = True
    dropped = [t for t in available if t not in kept]
    if kept:
        # Each stage started from the one before, whose values the missing terms had bent
        # (a specular colour standing in for ambient light); refit the chosen model from
        # the user's guesses too and keep the better of the two.
        _, again, again_bic = run(kept, originals)
        log.append(dict(_entry(free, ["diffuse"] + kept, again, again_bic, again.rmse < best.rmse), restart=True))
        if again.rmse < best.rmse:
            best, best_bic = again, again_bic
    log.append({"kept": ["diffuse"] + kept, "dropped": dropped,
                "why": f"a term is added while it lowers BIC = n log(max(SSR/n, noise^2)) + k log(n) "
                       f"by more than {MIN_BIC_DROP:g} (noise {level:.3g}); "
                       + ("none of " + ", ".join(dropped) + " did (they keep the scene's values)"
                          if dropped else "all did")})
    best.selection = log
    return best


# The scene fields that hold each term's values: (owner, fields).
_TERM_FIELDS = {"specular": ("material", ("specular", "shininess")), "ambient": ("material", ("ambient",)),
                "attenuation": ("lights", ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"))}


def _restore(fitted_scenes, originals, term):
    """The fitted scenes with `term` given back its value from the user's scenes."""
    owner, fields = _TERM_FIELDS[term]
    get = lambda obj: tuple(getattr(obj, f) for f in fields)
    return [fitted.replace(**{owner: eqx.tree_at(get, getattr(fitted, owner), get(getattr(orig, owner)))})
            for fitted, orig in zip(fitted_scenes, originals)]
