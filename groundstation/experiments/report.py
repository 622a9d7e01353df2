"""Markdown + PNG reports of the experiments (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from groundstation.experiments.thesis_11_1 import Results
    from groundstation.experiments.thesis_11_2 import PickPlaceResult


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mm(x: float) -> str:
    return f"{1e3 * x:.1f}" if math.isfinite(x) else "–"


def _s(x: float) -> str:
    return f"{x:.1f}" if math.isfinite(x) else "not settled"


def fig_xyz(path: Path, title: str, t: Sequence[float], ref: Sequence[Sequence[float]],
            act: Sequence[Sequence[float]], vlines: Sequence[float] = (), spans: Sequence[tuple[float, float]] = (),
            act_label: str = "CoM", extra: Sequence[Sequence[float]] | None = None, extra_label: str = "") -> None:
    """x, y, z against the reference (like Fig. 11.1 / 11.2b); ``spans`` shaded (e.g. pauses)."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(t, [r[i] for r in ref], "b--", lw=1.2, label="reference")
        ax.plot(t, [a[i] for a in act], "r-", lw=1.0, label=act_label)
        if extra is not None:
            ax.plot(t, [a[i] for a in extra], color="0.5", lw=0.8, label=extra_label)
        for v in vlines:
            ax.axvline(v, color="0.7", lw=0.6)
        for j, (a, b) in enumerate(spans):
            ax.axvspan(a, b, color="orange", alpha=0.3, label="paused" if j == 0 and i == 0 else None)
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_3d(path: Path, title: str, paths: dict[str, tuple[Sequence[Sequence[float]], str]],
           points: dict[str, Sequence[float]] | None = None) -> None:
    """3D paths (like Fig. 11.2a): ``paths`` label -> (points, matplotlib style)."""
    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for label, (pts, style) in paths.items():
        ax.plot([p[0] for p in pts], [p[1] for p in pts], [p[2] for p in pts], style, lw=1.0, label=label)
    for name, p in (points or {}).items():
        ax.scatter([p[0]], [p[1]], [p[2]], s=30)
        ax.text(p[0], p[1], p[2], f" {name}", fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------- §11.1
def write_11_1(res: Results, out_dir: Path) -> Path:
    """Figures per configuration, the 3D path, and ``report.md`` with the table and the claims."""
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# §11.1 in simulation: flight tests (a) no arm, (b) bar CoM-aware, (c) bar oblivious", ""]
    p = res.params
    lines += [f"Seed {p.seed}, {p.leg_s:g} s per leg, lockstep, 35 Hz loop, 28 ms mocap latency, 1 mm / 0.5 mrad "
              "mocap noise, battery sag (full 3S pack), the §11.1 gains (heading ky = 5 1/s). "
              "Errors are ||p − p*|| of the robot's CoM as built (bar included whatever the controller "
              "believes), from the mocap estimate; *tracked* is the point the controller flies (the vehicle in "
              "(a) and (c)). Steady: RMS over the last third of a leg. Settling: until the error stays within "
              "50 mm. Sat: ticks with a component of the bounded law beyond 90 % of its bound.", ""]
    lines += ["## Claims", ""]
    for c in res.claims:
        lines.append(f"- **{'holds' if c.holds else 'does NOT hold'}**: {c.text}. {c.evidence}.")
    for r in res.records.values():
        if not r.ok:
            lines.append(f"- **{r.config.label} did not complete**: {r.problem}.")
    lines += ["", "## Per leg", "",
              "| configuration | leg | RMS [mm] | max [mm] | steady [mm] | settling [s] | sat [%] | δ̂ clipped [%] "
              "| tracked RMS [mm] | tracked steady [mm] | steady z [mm] | δ̂_z end [m/s²] |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, legs in res.legs.items():
        label = res.records[k].config.label
        for m in legs:
            lines.append(f"| {label} | {m.name} | {_mm(m.rms_m)} | {_mm(m.max_m)} | {_mm(m.steady_m)} | "
                         f"{_s(m.settling_s)} | {100 * m.sat_frac:.1f} | {100 * m.clip_frac:.1f} | "
                         f"{_mm(m.track_rms_m)} | {_mm(m.track_steady_m)} | {_mm(m.steady_z_m)} | "
                         f"{m.delta_hat_z_end_m_s2:.2f} |")
    lines += ["", "## Whole sequence (mean over legs)", "",
              "| configuration | RMS [mm] | worst max [mm] | steady [mm] | tracked RMS [mm] | settled legs | "
              "mean settling [s] | sat [%] |", "|---|---|---|---|---|---|---|---|"]
    for k, s in res.summary.items():
        lines.append(f"| {res.records[k].config.label} | {_mm(s.rms_m)} | {_mm(s.max_m)} | {_mm(s.steady_m)} | "
                     f"{_mm(s.track_rms_m)} | {s.settled_legs}/5 | {_s(s.settling_s)} | {100 * s.sat_frac:.1f} |")
    lines += ["", "## Figures", ""]
    paths3d: dict[str, tuple[Sequence[Sequence[float]], str]] = {}
    styles = {"a": "g-", "b": "r-", "c": "m-", "b_no_integral": "c-", "b_pd": "y-"}
    for k, r in res.records.items():
        if not r.samples:
            continue
        t = [x.t_s - r.t_sequence_s for x in r.samples]
        name = f"fig_11_1_{k}.png"
        fig_xyz(out_dir / name, f"{r.config.label}: robot CoM vs reference", t, [x.ref_p_m for x in r.samples],
                [x.com_p_m for x in r.samples], vlines=[i * r.leg_s for i in range(1, 5)], act_label="CoM",
                extra=[x.tracked_p_m for x in r.samples] if r.config.oblivious else None,
                extra_label="tracked (vehicle)")
        lines.append(f"![{r.config.label}]({name})")
        paths3d[r.config.label] = ([x.com_p_m for x in r.samples], styles.get(k, "k-"))
        if not paths3d.get("reference"):
            paths3d["reference"] = ([x.ref_p_m for x in r.samples], "b--")
    if paths3d:
        fig_3d(out_dir / "fig_11_1_3d.png", "§11.1 CoM paths", paths3d)
        lines.append("![3D paths](fig_11_1_3d.png)")
    lines += ["", "## Set-up and deviations from the thesis", "",
              "- With the bar fitted, the vehicle's roll/pitch rate PIDs are scaled by the inertia ratio the bar adds "
              "(as AUTOTUNE would re-tune it); with the bare IRIS+ gains both bar configurations oscillate and tip "
              "over during the climb in this simulator.",
              "- MOT_THST_HOVER was learned with what the vehicle carries; the oblivious controller (c) computes the "
              "thrust for m_q alone (20 % short), which its integral action has to make up; once the battery sag "
              "adds to it, δ̂ sits at its 3 m/s² box and the vehicle sinks (in the full 30 s-leg run, to the floor).",
              "- Command path: the thesis's RC override in ACRO (ArduCopter's default ACRO, the simulated airframe's "
              "yaw rate tune: docs/simulator.md).",
              "- The step references are the thesis's (Hold legs); the PD ablation uses k1 = k2 = 1 1/s (the thesis "
              "gives none for PD in flight).", ""]
    md = out_dir / "report_11_1.md"
    md.write_text("\n".join(lines) + "\n")
    return md


# ---------------------------------------------------------------------- §11.2
def write_11_2(res: PickPlaceResult, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# §11.2 in simulation: pick and place", "",
             f"Seed {res.seed}. Outcome: **{res.status}** ({res.result}). Simulated {res.sim_s:.1f} s.", ""]
    lines += ["| figure | value |", "|---|---|",
              f"| load placed within {1e3 * res.place_tol_m:.0f} mm of Target 2 | {res.placed} |",
              f"| load final distance to Target 2 [mm] | {_mm(res.load_to_target2_m)} |",
              f"| RMS CoM error while flying [mm] | {_mm(res.rms_m)} |",
              f"| max CoM error [mm] | {_mm(res.max_m)} |",
              f"| descent pauses (count, total s) | {len(res.pauses)}, {sum(b - a for a, b in res.pauses):.1f} |",
              f"| gripper closings / failed grasp attempts | {res.gripper_closings} / {res.grasp_failures} |", ""]
    if res.samples:
        t = [s.t_s for s in res.samples]
        fig_3d(out_dir / "fig_11_2a.png", "§11.2 pick and place (Fig. 11.2a)",
               {"reference": ([s.ref_p_m for s in res.samples], "b--"),
                "end effector": ([s.eef_p_m for s in res.samples], "r-")},
               {"Home": res.home_m, "Target 1": res.target1_m, "Target 2": res.target2_m})
        fig_xyz(out_dir / "fig_11_2b.png", "§11.2 end effector vs reference (pauses shaded)", t,
                [s.ref_eef_p_m for s in res.samples], [s.eef_p_m for s in res.samples], spans=res.pauses,
                act_label="end effector")
        lines += ["![Fig 11.2a](fig_11_2a.png)", "", "![Fig 11.2b](fig_11_2b.png)", ""]
    lines += ["## Task events", "", "```", *res.events, "```", ""]
    if res.notes:
        lines += ["## Notes", "", *[f"- {n}" for n in res.notes], ""]
    md = out_dir / "report_11_2.md"
    md.write_text("\n".join(lines) + "\n")
    return md
