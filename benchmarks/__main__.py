"""The benchmark of issue 5: jaxphong against its peers, on this machine, in one run.

    python -m benchmarks [--quick] [--out results] [--sections forward,fits]

Writes under OUT: forward.csv, gradient.csv, fit.csv, diffuse_fit.csv (and
fit_scaling.csv in the full run), the charts forward_vs_pixels.png,
forward_vs_triangles.png and fits.png, the peers' raw JSON under peers/, and report.txt
(everything printed). Prints a table per section, the machine, and each speed bar of the
issue as measured against its bar, "met" or "missed".

Sections (see each module's docstring for exactly what is timed and what is excluded):
  forward (benchmarks/forward.py, forward_case.py, mesa_timing.py): the render grid, flat /
      gouraud / phong x 8 meshes (968 to 327,680 triangles) x 128..1024 pixels square;
      jaxphong per case in a fresh process (warm median, compile apart, peak RSS), Mesa
      llvmpipe on the same scenes, jaxrenderer on the phong cases within its time cap;
      and the gradient of an image loss w.r.t. the material on the same grid.
  terms (benchmarks/terms.py): shading gradient and fit step with the whole lighting
      equation compiled against only the terms the scene uses (jp.simplify).
  fits (benchmarks/fits.py): every solver of `fitting.fit` on kd, ks, shininess and on
      those plus attenuation; a hand-written optax Adam loop; the diffuse-colour fit
      beside DEODR and Mitsuba 3.
--quick: a subset of the grid (gouraud and phong; suzanne, bunny, sphere5k, sphere328k;
128 and 512, bunny gouraud also at 1024; the gradient on three of those cases), 3
repeats, shorter caps and step limits: a few minutes on a quiet 2-core machine. The full
run measures all 96 cases, each with its gradient, and takes far longer.
Peers run from their own venvs (.peers/<peer>, made by benchmarks/peers/setup.sh); one
that is missing is reported as "not installed", never silently left out.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from . import common


def slope(rows, x):
    """Log-log slope of forward_ms against `x` between the two largest values of x."""
    rs = sorted((r for r in rows if r.get("forward_ms")), key=lambda r: r[x])
    if len(rs) < 2 or rs[-1][x] == rs[-2][x]:
        return None
    a, b = rs[-2], rs[-1]
    return math.log(b["forward_ms"] / a["forward_ms"]) / math.log(b[x] / a[x])


def bars(forward_rows, fits, log) -> None:
    verdict = lambda ok: "met" if ok else "missed"
    log("Speed bars of issue 5 (measured vs bar)")
    if forward_rows is not None:
        case = next((r for r in forward_rows if (r["mesh"], r["size"], r["shading"]) == ("bunny", 512, "gouraud")),
                    None)
        if case and case.get("jaxphong_over_mesa") is not None:
            x = case["jaxphong_over_mesa"]
            log(f"  forward gouraud bunny 512x512 within 5x of Mesa llvmpipe: {case['forward_ms']:.1f} ms vs "
                f"{case['mesa_ms']:.1f} ms = {x:.2f}x (bar <= 5x): {verdict(x <= 5)}")
        else:
            log("  forward gouraud bunny 512x512 vs Mesa: not measured "
                + (f"({case.get('mesa_skipped') or case.get('error')})" if case else "(case not in this grid)"))
        both = [(r, r["jaxrenderer_over_jaxphong"], "forward") for r in forward_rows
                if r.get("jaxrenderer_over_jaxphong") is not None]
        both += [(r, r["jaxrenderer_grad_over_jaxphong"], "gradient") for r in forward_rows
                 if r.get("jaxrenderer_grad_over_jaxphong") is not None]
        if both:
            r, x, what = min(both, key=lambda t: t[1])
            log(f"  >= 100x faster than jaxrenderer on every case both ran ({len(both)} comparisons): slowest "
                f"margin {x:.0f}x ({what}, {r['mesh']} {r['size']} phong) (bar >= 100x): {verdict(x >= 100)}")
            for r, x, what in sorted(both, key=lambda t: t[1]):
                if x < 100:
                    log(f"      below the bar: {what} {r['mesh']} {r['size']}: {x:.0f}x")
        else:
            why = {r.get("jaxrenderer_skipped") for r in forward_rows if r["shading"] == "phong"}
            log(f"  >= 100x faster than jaxrenderer: no case both ran ({'; '.join(sorted(map(str, why)))[:200]})")
        mem = [r for r in forward_rows if r["mesh"] == "bunny" and r["size"] == 1024 and r.get("forward_peak_mib")]
        if mem:
            worst = max(mem, key=lambda r: r["forward_peak_mib"])
            gib = worst["forward_peak_mib"] / 1024
            extra = ""
            grads = [r["grad_peak_mib"] for r in mem if r.get("grad_peak_mib")]
            if grads:
                extra = f"; with the gradient also compiled and run: {max(grads) / 1024:.2f} GiB"
            log(f"  memory, bunny 1024x1024 forward: peak RSS {gib:.2f} GiB ({worst['shading']}; process baseline "
                f"{worst['baseline_peak_mib'] / 1024:.2f} GiB){extra} (bar < 2 GiB): {verdict(gib < 2)}")
        else:
            log("  memory, bunny 1024x1024: not measured in this grid")
        g = [r for r in forward_rows if r["shading"] == "gouraud" and r.get("forward_ms")]
        px = {m: slope([r for r in g if r["mesh"] == m], "pixels") for m in {r["mesh"] for r in g}}
        tr = {s: slope([r for r in g if r["size"] == s], "triangles") for s in {r["size"] for r in g}}
        px = {k: v for k, v in px.items() if v is not None}
        tr = {k: v for k, v in tr.items() if v is not None}
        if px or tr:
            worst = max(list(px.values()) + list(tr.values()))
            log("  time about linear in pixels + triangles (log-log slope between the two largest cases, gouraud; "
                "bar: every slope <= 1.2): pixels " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(px.items()))
                + "; triangles " + ", ".join(f"{k}px {v:.2f}" for k, v in sorted(tr.items()))
                + f": {verdict(worst <= 1.2)}")
    if fits is not None:
        lm = next((r for r in fits["fit"] if r["free"] == "kd,ks,shininess" and r["solver"] == "lm"), None)
        if lm:
            best = min((r for r in fits["fit"] if r["free"] == "kd,ks,shininess"), key=lambda r: r["seconds"])
            log(f"  whole fit kd, ks, shininess 256x256 (LM) under 0.2 s: {lm['seconds']:.3f} s, {lm['steps']} steps, "
                f"error {lm['max_rel_err']:.1e} (fastest solver: {best['solver']} {best['seconds']:.3f} s) "
                f"(bar < 0.2 s): {verdict(lm['seconds'] < 0.2)}")
            from .fits import best_adam
            ad = [r for r in fits["adam"] if r["free"] == "kd,ks,shininess"]
            if ad:
                b = best_adam(ad)
                x = b["over_lm"]
                if not b["over_lm_is_lower_bound"]:
                    v = verdict(x >= 10)
                    txt = f"{x:.0f}x"
                elif x >= 10:
                    v, txt = "met", f">= {x:.0f}x (Adam hit its step cap first)"
                else:
                    v, txt = "not determined (Adam hit its step cap; raise it)", f">= {x:.1f}x"
                t3 = [r["seconds_to_1e-3"] for r in ad if r["seconds_to_1e-3"] is not None]
                lenient = (f"; Adam only to error 1e-3: {min(t3):.2f} s = {min(t3) / lm['seconds']:.0f}x LM's whole "
                           f"fit") if t3 else "; Adam never reached error 1e-3"
                log(f"  >= 10x less wall time than the Adam baseline at LM's error {lm['max_rel_err']:.1e}: "
                    f"best {b['solver']} {b['seconds']:.2f} s, {txt}{lenient} (bar >= 10x): {v}")
        d = [r for r in fits["diffuse"] if r.get("subdivisions") == 4]
        ours = next((r for r in d if r["tool"] == "jaxphong"), None)
        if ours:
            ok_err = ours["final_error"] < 1e-3
            log(f"  diffuse-colour fit, 5,120-face sphere 256x256: jaxphong LM whole fit {ours['seconds']:.3f} s "
                f"to error {ours['final_error']:.1e} (bar: error < 1e-3): {verdict(ok_err)}")
            for peer in ("deodr", "mitsuba"):
                r = next((x for x in d if x["tool"] == peer), None)
                if r is None or r.get("skipped"):
                    log(f"    less wall time than {peer}: not measured ({r.get('skipped') if r else 'not run'})")
                    continue
                t3, t2 = r.get("seconds_to_1e-3"), r.get("seconds_to_1e-2")
                if t3 is None:
                    log(f"    less wall time than {peer}: {peer} never reached 1e-3 in {fmt_it(r)} iterations "
                        f"(to 1e-2: {common.fmt(t2, '.3f')} s; final error {common.fmt(r.get('final_error'), '.1e')}),"
                        f" jaxphong's whole fit {ours['seconds']:.3f} s: "
                        + verdict(ok_err and (t2 is None or ours["seconds"] < t2)))
                else:
                    log(f"    less wall time than {peer}: {peer} to 1e-3 in {t3:.3f} s (to 1e-2 {common.fmt(t2, '.3f')}"
                        f" s), jaxphong's whole fit {ours['seconds']:.3f} s, {t3 / ours['seconds']:.1f}x less: "
                        + verdict(ok_err and ours["seconds"] < t3))


def fmt_it(r):
    return common.fmt(r.get("iterations"), "g")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a subset that finishes in a few minutes")
    p.add_argument("--out", default="results", help="folder for CSVs, charts and the peers' JSON")
    p.add_argument("--sections", default="forward,fits,terms", help="comma-separated: forward, fits, terms")
    args = p.parse_args(argv)
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    unknown = sections - {"forward", "fits", "terms"}
    if unknown:
        p.error(f"--sections: unknown {sorted(unknown)}")
    os.makedirs(args.out, exist_ok=True)
    log = common.Tee()
    start = time.perf_counter()
    m = common.machine()
    mline = common.machine_line(m)
    log(f"python -m benchmarks{' --quick' if args.quick else ''} --out {args.out}")
    log(mline)
    short_machine = f"{m['cpu']}, {m['cores']} cores, jax {m['jax']}"

    from . import charts, peer_runner

    for peer in ("jaxrenderer", "deodr", "mitsuba"):
        log(f"peer {peer}: " + (peer_runner.installed(peer) or "installed"))

    forward_rows = fits = None
    if "forward" in sections:
        from . import forward
        log("\n== forward render and gradient grid ==")
        forward_rows = forward.run(args.quick, args.out, log)
        common.write_csv(os.path.join(args.out, "forward.csv"), forward.csv_rows(forward_rows, forward.FORWARD_FIELDS))
        grad_rows = [r for r in forward_rows if r.get("grad")]
        common.write_csv(os.path.join(args.out, "gradient.csv"), forward.csv_rows(grad_rows, forward.GRADIENT_FIELDS))
        log("")
        log(forward.report(forward_rows))
        for path in charts.forward_charts(forward_rows, args.out, short_machine):
            log(f"wrote {path}")
    if "fits" in sections:
        from . import fits as fits_mod
        log("\n== fitting ==")
        fits = fits_mod.run(args.quick, args.out, log)
        common.write_csv(os.path.join(args.out, "fit.csv"), fits["fit"] + fits["adam"])
        common.write_csv(os.path.join(args.out, "diffuse_fit.csv"), fits["diffuse"])
        if fits["scaling"]:
            common.write_csv(os.path.join(args.out, "fit_scaling.csv"), fits["scaling"])
        log("")
        log(fits_mod.report(fits))
        path = charts.fit_chart(fits, args.out, short_machine)
        if path:
            log(f"wrote {path}")
    if "terms" in sections:
        from . import terms
        log("\n== the lighting terms a scene uses (jp.simplify) ==")
        common.write_csv(os.path.join(args.out, "terms.csv"), terms.run(args.quick, log))
    log("")
    bars(forward_rows, fits, log)
    log(f"\n{mline}")
    log(f"total {time.perf_counter() - start:.0f} s; CSVs, charts and peers/ under {args.out}")
    with open(os.path.join(args.out, "report.txt"), "w") as fh:
        fh.write("\n".join(log.lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
