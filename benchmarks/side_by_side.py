"""jaxphong and jaxrenderer on a few phong cases, one right after the other.

    python -m benchmarks.side_by_side [MESH:SIZE ...]      (default: suzanne:128 suzanne:512)

The cases of the full grid nearest the 100x bar, re-measured without the hour-long run:
each jaxphong case runs exactly as `python -m benchmarks` runs it (`forward.run_case`:
its own process, forward and gradient, at least a second of warm calls), then
jaxrenderer's peer on the same exported scene (its venv from `peers/setup.sh`, 60 s cap,
5 repeats, jaxphong's image as the coverage reference). Prints one JSON line per case.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile

from . import forward


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("cases", nargs="*", default=["suzanne:128", "suzanne:512"])
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="jaxphong-side-") as tmp:
        for case in a.cases:
            mesh, size = case.split(":")[0], int(case.split(":")[1])
            case = {"mesh": mesh, "size": size, "shading": "phong", "grad": True}
            row = forward.run_case(case, 5, 900, forward.image_path(tmp, case), 1.0)
            res = forward.jaxrenderer_row(row, tmp, 60, 5, None)
            print(json.dumps({
                "case": f"{mesh} {size}x{size} phong", "error": row.get("error"),
                "jaxphong_forward_ms": row.get("forward_ms"), "forward_n": row.get("forward_n"),
                "forward_iqr_ms": row.get("forward_iqr_ms"), "jaxphong_grad_ms": row.get("grad_ms"),
                "grad_iqr_ms": row.get("grad_iqr_ms"), "compile_s": row.get("compile_s"),
                "grad_compile_s": row.get("grad_compile_s"),
                "jaxrenderer_forward_ms": res.get("forward_ms"), "jaxrenderer_backward_ms": res.get("backward_ms"),
                "jaxrenderer_coverage_iou": res.get("coverage_iou"), "jaxrenderer_skipped": res.get("skipped"),
                "forward_ratio": row["jaxrenderer_over_jaxphong"],
                "grad_ratio": row["jaxrenderer_grad_over_jaxphong"]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
