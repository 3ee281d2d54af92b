"""The benchmark's charts (matplotlib, Agg backend, PNG), drawn from the measured rows.

  forward_vs_pixels.png     gouraud forward time against pixels, log-log, one line per
                            mesh (jaxphong solid, Mesa llvmpipe dashed, same colour);
  forward_vs_triangles.png  gouraud forward time against triangles, log-log, one line per
                            resolution (jaxphong solid, Mesa dashed);
  fits.png                  whole-fit seconds per solver (and the hand-written Adam loop)
                            for each fitting problem, and the diffuse-colour fit per tool.
"""

from __future__ import annotations

import os

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _lines(ax, rows, key, group, label_fmt):
    groups = sorted({r[group] for r in rows}, key=lambda g: min(r.get("triangles") or 0 for r in rows
                                                                if r[group] == g) if group == "mesh" else g)
    for i, g in enumerate(groups):
        rs = sorted((r for r in rows if r[group] == g and r.get("forward_ms") is not None), key=lambda r: r[key])
        if not rs:
            continue
        colour = f"C{i % 10}"
        ax.plot([r[key] for r in rs], [r["forward_ms"] for r in rs], "o-", color=colour,
                label=f"{label_fmt(g)} jaxphong")
        ms = [r for r in rs if r.get("mesa_ms") is not None]
        if ms:
            ax.plot([r[key] for r in ms], [r["mesa_ms"] for r in ms], "s--", color=colour, alpha=0.7,
                    label=f"{label_fmt(g)} Mesa")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


def forward_charts(rows: list[dict], out_dir: str, machine: str) -> list[str]:
    g = [r for r in rows if r["shading"] == "gouraud" and r.get("triangles")]
    paths = []
    if not g:
        return paths
    fig, ax = plt.subplots(figsize=(8, 5.5))
    tris = {r["mesh"]: r["triangles"] for r in g}
    _lines(ax, g, "pixels", "mesh", lambda m: f"{m} ({tris[m]:,} tris)")
    sizes = sorted({r["size"] for r in g})
    ax.set_xticks([s * s for s in sizes], [f"{s}x{s}" for s in sizes])
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.set_xlabel("pixels (image width x height, log scale)")
    ax.set_ylabel("forward render time, ms (warm median)")
    ax.set_title(f"Forward render time against pixels, gouraud; solid jaxphong, dashed Mesa llvmpipe\n{machine}",
                 fontsize=9)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "forward_vs_pixels.png"))
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 5.5))
    _lines(ax, g, "triangles", "size", lambda s: f"{s}x{s}")
    ax.set_xlabel("triangles (log scale)")
    ax.set_ylabel("forward render time, ms (warm median)")
    ax.set_title(f"Forward render time against triangles, gouraud; solid jaxphong, dashed Mesa llvmpipe\n{machine}",
                 fontsize=9)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "forward_vs_triangles.png"))
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def fit_chart(fits: dict, out_dir: str, machine: str) -> str | None:
    problems = list(dict.fromkeys(r["problem"] for r in fits["fit"]))
    diffuse = fits["diffuse"]
    n = len(problems) + (1 if diffuse else 0)
    if n == 0:
        return None
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4.8), squeeze=False)
    for ax, problem in zip(axes[0], problems):
        rows = [r for r in fits["fit"] + fits["adam"] if r["problem"] == problem]
        labels = [r["solver"] if r["tool"].startswith("jaxphong") else f"hand {r['solver']}" for r in rows]
        colours = ["C0" if r["tool"].startswith("jaxphong") else "C3" for r in rows]
        ax.barh(range(len(rows)), [r["seconds"] for r in rows], color=colours, height=0.6)
        for i, r in enumerate(rows):
            tag = f" {r['seconds']:.2f} s, err {r['max_rel_err']:.0e}"
            if r.get("over_lm_is_lower_bound"):
                tag += " (cap)"
            ax.text(r["seconds"], i, tag, va="center", fontsize=7)
        # Where the hand-written loop first got to error 1e-3 (LM's whole fit goes much further).
        marks = [(r["seconds_to_1e-3"], i) for i, r in enumerate(rows) if r.get("seconds_to_1e-3")]
        if marks:
            ax.plot([m[0] for m in marks], [m[1] for m in marks], "k|", markersize=14, label="hand Adam at error 1e-3")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_yticks(range(len(rows)), labels, fontsize=8)
        ax.set_ylim(len(rows) - 0.4, -0.6)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlim(min(r["seconds"] for r in rows) / 3, max(r["seconds"] for r in rows) * 12)  # room for labels
        ax.set_xlabel("whole-fit wall time, s (after compilation, log)")
        ax.set_title(problem, fontsize=9)
    if diffuse:
        ax = axes[0][-1]
        scenes = list(dict.fromkeys(r["scene"] for r in diffuse))
        tools = list(dict.fromkeys(r["tool"] for r in diffuse))
        width = 0.8 / max(len(scenes), 1)
        for j, scene in enumerate(scenes):
            for i, tool in enumerate(tools):
                r = next((x for x in diffuse if x["scene"] == scene and x["tool"] == tool), None)
                if r is None:
                    continue
                y = i + j * width
                if r.get("skipped"):
                    ax.text(0.0, y, f"  {tool}: {r['skipped'][:40]}", va="center", fontsize=6,
                            transform=ax.get_yaxis_transform())
                    continue
                for key, marker in (("seconds_to_1e-2", "o"), ("seconds_to_1e-3", "D")):
                    if r.get(key):
                        ax.plot(r[key], y, marker, color=f"C{j}",
                                label=f"{scene.split(',')[1].strip()}, to {key[-4:]}")
        handles, labels = ax.get_legend_handles_labels()
        uniq = dict(zip(labels, handles))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7)
        ax.set_yticks([i + width * (len(scenes) - 1) / 2 for i in range(len(tools))], tools, fontsize=8)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.invert_yaxis()
        ax.set_xlabel("wall time to max |kd error| < 1e-2 / 1e-3, s (log)")
        ax.set_title("diffuse-colour fit, sphere 256x256", fontsize=9)
    fig.suptitle(f"Fitting wall time; {machine}", fontsize=9)
    fig.tight_layout()
    path = os.path.join(out_dir, "fits.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
