"""Depth discontinuities: the reweighted methods against least squares on scenes with a jump.

    python benchmarks/jumps.py --quick   # 128²: results/jumps/quick/
    python benchmarks/jumps.py --full    # 512², and the robust method's time at 1024²: results/jumps/full/
    python benchmarks/jumps.py --full --timing-only   # the 1024² times again, the 512² rows kept

Scenes (`heightrecon.surfaces`, pixel units, exact slopes at the pixels as rendering gives them):

- ``ledge``: a cliff of 0.15 W from the top edge to a third of the way down, where it opens into a
  ramp, on a hill; ``spiral``: a spiral ramp climbing 0.15 W per turn around a masked hole, its
  cliff running to the left edge. In both the surfaces connect around the end of the jump, so
  the jump is what integrating around it gives, and the cliff is the shortest cut explaining it.
- ``hill`` and ``masked hill``: the same scenes without their jump (smooth).

Each is seen by an orthographic camera (`reconstruct_slopes` on the slopes, y down) and by a
perspective one (`reconstruct_depth` on the camera-space normals of `surfaces.seen_by`, focal
length W pixels, principal point at the centre, distance 3), clean and with noise of the size
networks give (slopes: Gaussian, σ = 0.05; normals: Gaussian on each component, σ = 0.03,
renormalized). Every call is the user's, eager, in float32:

- ``least squares``: ``method="auto"`` with the trapezoid rule (``"pixel-centred"``);
- ``bilateral``: `heightrecon.Bilateral` (bilateral normal integration's weights, k = 2);
- ``robust``: `heightrecon.Robust` (Cauchy, scale 0.2).

MADE is the mean absolute depth error after the best offset (orthographic: the median
difference) or scale (perspective: the median ratio), over the scene's pixels (those whose noisy
normal faces away from the camera are left out by `reconstruct_depth`, and here); ``jump`` is the
error of the height difference across the cliff (pixels four apart) in per cent of the jump.
Steps are the reweighting steps (one CG solve each); time is the best of two warm calls, and
``× LS`` divides it by the least-squares call's in the same run.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import suite_options  # noqa: E402
from tables import markdown  # noqa: E402

import heightrecon as hr  # noqa: E402
from heightrecon import surfaces  # noqa: E402

SCENES = {
    "ledge": lambda shape: surfaces.ledge(shape),
    "spiral": lambda shape: surfaces.spiral(shape),
    "hill": lambda shape: surfaces.ledge(shape, jump=0.0),
    "masked hill": lambda shape: surfaces.spiral(shape, jump=0.0),
}
METHODS = {"least squares": "auto", "bilateral": hr.Bilateral(), "robust": hr.Robust()}
NOISE = {"orthographic": 0.05, "perspective": 0.03}


def _timed(call, repeats: int = 2):
    result = call()
    jax.block_until_ready(result)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        result = call()
        jax.block_until_ready(result)
        best = min(best, time.perf_counter() - start)
    return result, best


def made_error(estimate: np.ndarray, truth: np.ndarray, inside: np.ndarray, *, scale: bool) -> float:
    """The mean absolute depth error (MADE) inside, after the best offset (or with `scale`, the
    best scale, for a perspective view's depth)."""
    inside = inside & np.isfinite(estimate)  # a perspective view leaves out normals facing away
    e, t = estimate[inside], truth[inside]
    if scale:
        e = e * np.median(t / e)
    else:
        e = e - np.median(e - t)
    return float(np.mean(np.abs(e - t)))


def jump_error(estimate: np.ndarray, scene: surfaces.Scene) -> float:
    """The error of the height difference across the scene's cliff, in parts of its jump."""
    r0, c0, r1, c1 = scene.across
    found, truth = estimate[r1, c1] - estimate[r0, c0], scene.height[r1, c1] - scene.height[r0, c0]
    kept = np.isfinite(found)
    return float(abs(np.median(found[kept]) - np.median(truth[kept])) / scene.jump)


def _in_log_depth(scene: surfaces.Scene, depth: np.ndarray) -> surfaces.Scene:
    """`scene` as the field a perspective view integrates: log depth, and its jump in it."""
    r0, c0, r1, c1 = scene.across
    log_depth = np.log(depth)
    return scene._replace(height=log_depth, jump=float(abs(np.median(log_depth[r1, c1] - log_depth[r0, c0]))))


def noisy_slopes(scene: surfaces.Scene, noise: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """The scene's slopes with Gaussian noise of std `noise` (gx drawn first), NaN outside its
    mask; float64."""
    gx = scene.gx + noise * rng.standard_normal(scene.gx.shape)
    gy = scene.gy + noise * rng.standard_normal(scene.gy.shape)
    if scene.mask is not None:
        gx, gy = np.where(scene.mask, gx, np.nan), np.where(scene.mask, gy, np.nan)
    return gx, gy


def beside_a_baseline(size: int, theirs) -> list[dict]:
    """The baseline scripts' rows at `size`: for each scene and orthographic noise level (the
    draws of `run`), another tool's results, ``theirs(scene, inside, gx, gy)`` → a list of
    ``(label, heights, seconds)`` (the slopes NaN outside the scene's mask), then
    `heightrecon_beside`'s, each scored and printed by `baseline_rows`."""
    rows = []
    for name, make in SCENES.items():
        scene = make((size, size))
        inside = np.ones(scene.height.shape, bool) if scene.mask is None else scene.mask
        for noise in (0.0, NOISE["orthographic"]):
            gx, gy = noisy_slopes(scene, noise, np.random.default_rng(0))
            found = theirs(scene, inside, gx, gy) + heightrecon_beside(scene, gx, gy)
            rows += baseline_rows(name, noise, scene, found, echo=lambda line: print(line, flush=True))
    return rows


def heightrecon_beside(scene: surfaces.Scene, gx: np.ndarray, gy: np.ndarray) -> list[tuple[str, np.ndarray, float]]:
    """What the baseline scripts run beside another tool's code on the same slopes (NaN outside
    the scene's mask): least squares, `Bilateral` and `Robust`, each a user's eager call in
    float32, as ``(label, heights, seconds)``."""
    g32 = (gx.astype(np.float32), gy.astype(np.float32))
    found = []
    for label, method in (("least squares", "auto"), ("Bilateral", hr.Bilateral()), ("robust", hr.Robust())):
        call = lambda m=method: hr.reconstruct_slopes(*g32, method=m, mask=scene.mask)  # noqa: E731
        result, seconds = _timed(call)
        found.append((label, np.asarray(result.height, np.float64), seconds))
    return found


def baseline_rows(name: str, noise: float, scene: surfaces.Scene, found, echo=print) -> list[dict]:
    """The baseline scripts' rows: each ``(label, heights, seconds)`` of `found` scored by MADE
    (after the best offset) and jump error on the scene, and printed."""
    inside = np.ones(scene.height.shape, bool) if scene.mask is None else scene.mask
    rows = []
    for label, depth, seconds in found:
        row = {"scene": name, "noise": noise, "method": label, "seconds": seconds}
        row["made"] = made_error(depth, scene.height, inside, scale=False)
        row["jump_error"] = jump_error(depth, scene) if scene.jump > 0 else None
        rows.append(row)
        jump = f" jump {100 * row['jump_error']:.1f}%" if row["jump_error"] is not None else ""
        echo(f"{name:12s} noise {noise:<5g} {label:26s} MADE {row['made']:.4g}{jump} {seconds:.2f} s")
    return rows


def baseline_table(rows: list[dict]) -> str:
    body = [
        [
            r["scene"],
            f"{r['noise']:g}",
            r["method"],
            f"{r['made']:.4g}",
            "" if r["jump_error"] is None else f"{100 * r['jump_error']:.1f}%",
            f"{r['seconds']:.3f}",
        ]
        for r in rows
    ]
    return markdown(["scene", "noise", "method", "MADE", "jump error", "time (s)"], body)


def _orthographic(scene: surfaces.Scene, noise: float, rng):
    gx, gy = (g.astype(np.float32) for g in noisy_slopes(scene, noise, rng))

    def call(method):
        return lambda: hr.reconstruct_slopes(gx, gy, method=method, mask=scene.mask)

    return call, scene.height, lambda result: np.asarray(result.height, np.float64), lambda r: r


def _perspective(scene: surfaces.Scene, noise: float, rng):
    width = scene.height.shape[1]
    camera = hr.Camera(width, width, (width - 1) / 2, (scene.height.shape[0] - 1) / 2)
    depth, normals = surfaces.seen_by(scene, camera)
    normals = normals + noise * rng.standard_normal(normals.shape)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    if scene.mask is not None:
        normals = np.where(scene.mask[..., None], normals, 0.0)
    normals = normals.astype(np.float32)

    def call(method):
        return lambda: hr.reconstruct_depth(normals, camera, "pixel-centred", method=method, mask=scene.mask)

    # The depth's log is the field the methods integrate: the jump is measured on it.
    return call, depth, lambda result: np.asarray(result.depth, np.float64), lambda r: r.log_depth


def run(size: int, echo=print, keep=None) -> list[dict]:
    rows = []
    for camera, view in (("orthographic", _orthographic), ("perspective", _perspective)):
        for name, make in SCENES.items():
            scene = make((size, size))
            inside = np.ones(scene.height.shape, bool) if scene.mask is None else scene.mask
            for noise in (0.0, NOISE[camera]):
                call, truth, values, solution = view(scene, noise, np.random.default_rng(0))
                base = None
                for label, method in METHODS.items():
                    result, seconds = _timed(call(method))
                    estimate = values(result)
                    made = made_error(estimate, truth, inside, scale=camera == "perspective")
                    jumped = scene.jump > 0
                    field, measured = (
                        (np.log(estimate), _in_log_depth(scene, truth))
                        if camera == "perspective"
                        else (estimate, scene)
                    )
                    solved = solution(result)
                    row = {
                        "camera": camera,
                        "scene": name,
                        "noise": noise,
                        "method": label,
                        "made": made,
                        "jump_error": jump_error(field, measured) if jumped else None,
                        "steps": int(np.max(np.asarray(solved.iterations))) if label != "least squares" else 0,
                        "converged": bool(np.all(np.asarray(solved.converged))),
                        "seconds": seconds,
                    }
                    if base is None:
                        base = row
                    row["ratio"] = made / base["made"]
                    row["cost"] = seconds / base["seconds"]
                    rows.append(row)
                    echo(
                        f"{camera:12s} {name:12s} noise {noise:<5g} {label:13s} MADE {made:.4g} "
                        f"({row['ratio']:.3f} × LS) steps {row['steps']} {seconds:.3f} s",
                    )
                    if keep is not None:
                        keep(rows)
    return rows


def timing(size: int, echo=print) -> list[dict]:
    """The robust method's time on the noisy orthographic ledge at `size`, against least squares,
    with its defaults (the weight floor scaled to the grid: 5e-5 at 1024²; its solves
    preconditioned by multigrid from 1024²), with steps solved to 1e-3 (the cut comes out
    softer), with the floor of a 512² grid, 1e-4, and with the transform preconditioner of
    smaller grids (`CG(preconditioner="transform")`): each with its MADE (× least squares') and
    jump error, since the floor decides how much of the jump leaks through the cut, and the time
    of its first call (compiling included)."""
    scene = surfaces.ledge((size, size))
    call, truth, values, _ = _orthographic(scene, NOISE["orthographic"], np.random.default_rng(0))
    inside = np.ones(scene.height.shape, bool)
    plain_result, plain = _timed(call("auto"))
    plain_made = made_error(values(plain_result), truth, inside, scale=False)
    rows = []
    for label, method in (
        ("robust", hr.Robust()),
        ("robust, steps to 1e-3", hr.Robust(step_rtol=1e-3)),
        ("robust, floor 1e-4", hr.Robust(floor=1e-4)),
        ("robust, transform preconditioner", hr.Robust(least_squares=hr.CG(throw=False, preconditioner="transform"))),
    ):
        start = time.perf_counter()
        jax.block_until_ready(call(method)())
        first = time.perf_counter() - start
        result, seconds = _timed(call(method), repeats=1)
        estimate = values(result)
        row = {
            "size": size,
            "method": label,
            "seconds": seconds,
            "first_seconds": first,
            "ls_seconds": plain,
            "steps": int(result.iterations),
            "ratio": made_error(estimate, truth, inside, scale=False) / plain_made,
            "jump_error": jump_error(estimate, scene),
        }
        rows.append(row)
        echo(
            f"{size}² {label}: {seconds:.2f} s ({row['steps']} steps), least squares {plain:.3f} s; "
            f"MADE {row['ratio']:.3f} × LS, jump error {row['jump_error']:.1%}"
        )
    return rows


def table(rows: list[dict]) -> str:
    headers = [
        *("camera", "scene", "noise", "method", "MADE", "× LS", "jump error"),
        *("steps", "converged", "time (s)", "× LS time"),
    ]
    cells = [
        [
            r["camera"],
            r["scene"],
            f"{r['noise']:g}",
            r["method"],
            f"{r['made']:.4g}",
            f"{r['ratio']:.3f}",
            "" if r["jump_error"] is None else f"{100 * r['jump_error']:.1f}%",
            r["steps"],
            "yes" if r["converged"] else "no",
            f"{r['seconds']:.3f}",
            f"{r['cost']:.1f}",
        ]
        for r in rows
    ]
    return markdown(headers, cells)


def timing_table(rows: list[dict]) -> str:
    headers = ["size", "method", "steps", "time (s)", "first call (s)", "least squares (s)", "MADE × LS", "jump error"]
    cells = [
        [
            f"{r['size']}²",
            r["method"],
            r["steps"],
            f"{r['seconds']:.2f}",
            f"{r['first_seconds']:.1f}" if "first_seconds" in r else "",
            f"{r['ls_seconds']:.3f}",
            f"{r['ratio']:.3f}",
            f"{r['jump_error']:.1%}",
        ]
        for r in rows
    ]
    return markdown(headers, cells)


def main(argv=None) -> None:
    parser = suite_options.parser(__doc__, "jumps", quick="128²", full="512², and the time at 1024²")
    parser.add_argument("--size", type=int, help="grid side (overrides the mode's)")
    parser.add_argument("--timing-only", action="store_true", help="with --full: rerun the 1024² times only")
    args = parser.parse_args(argv)
    size = args.size or (512 if args.full else 128)
    out = suite_options.folder(args, "jumps")

    def keep(rows, times=()):
        (out / "jumps.json").write_text(json.dumps({"size": size, "rows": rows, "timing": list(times)}, indent=1))
        text = table(rows) + "\n"
        if times:
            text += "\n" + timing_table(list(times)) + "\n"
        (out / "jumps.md").write_text(text)

    if args.timing_only:
        rows = json.loads((out / "jumps.json").read_text())["rows"]
    else:
        rows = run(size, keep=keep)
    times = timing(1024) if args.full else []
    keep(rows, times)
    print(table(rows))
    if times:
        print(timing_table(times))
    from run import update_suite_tables

    update_suite_tables("jumps")  # the report's tables of this suite are these


if __name__ == "__main__":
    main()
