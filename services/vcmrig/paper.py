"""``vcmrig paper``: regenerate the paper's results (Figs. 5–6 and comparison tables).

Every figure and number is produced here from seeded simulations of the emulator; nothing is copied
from the paper. The experiments:

1. Convergence of the RIVE estimate (paper Fig. 5) on the default closed-loop cubic moves.
2. Tracking with adaptive compensation (paper Fig. 6).
3. RLS vs the paper's RIVE vs vcmrig's default estimator under white and AR(1) coloured noise:
   final m and b errors against the emulator's truth, over several seeds.
4. Compensation off / adaptive / true-parameter feedforward: RMS tracking error.
5. A payload step 0.5 -> 0.8 kg with forgetting factor 0.98: how the estimates follow.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from vcmrig.scenario import load_scenario
from vcmrig.settings import Settings, with_overrides
from vcmrig.simulate import SimulationRun, run_scenario


@dataclass
class PaperReport:
    table: str
    files: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)


def _final_errors(run: SimulationRun) -> dict[str, dict[str, float]]:
    res = run.result
    m_true, b_true = float(res.m_true[-1]), float(res.b_true[-1])
    out = {}
    for name, tr in res.params.items():
        if tr.k.size == 0:
            continue
        out[name] = {
            "m_err_pct": 100.0 * (float(tr.m[-1]) - m_true) / m_true,
            "b_err_pct": 100.0 * (float(tr.b[-1]) - b_true) / b_true,
        }
    return out


def _rms(run: SimulationRun) -> float:
    vals = [m["rms_error"] for m in run.metrics if m.get("rms_error") is not None]
    return float(np.mean(vals)) if vals else float("nan")


def _fig5(settings: Settings, res: Any, path: Path, report: PaperReport) -> str:
    """Fig. 5: theta of the compensation source; m of every estimator against the truth; and
    |m error| of every estimator on a log scale (RLS's bias and RIVE's convergence side by
    side). The plotted error series go into ``report.data["fig5"]``."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 9.5), sharex=False)
    tr = res.params.get(settings.compensation_source() or "default")
    if tr is not None and tr.k.size:
        names = ("a1", "a2", "b1 x1e5", "b2 x1e5")
        scale = (1.0, 1.0, 1e5, 1e5)
        for i in range(4):
            axes[0].plot(tr.k, tr.theta[:, i] * scale[i], label=names[i])
        axes[0].set_xlabel("sample k")
        axes[0].set_ylabel("theta")
        axes[0].legend(loc="right")
    axes[0].set_title("Fig. 5: convergence of the estimated model parameters")
    errors: dict[str, dict[str, list[float]]] = {}
    for name, est in res.params.items():
        if est.k.size == 0:
            continue
        t = est.k * res.T
        m_true = np.interp(t, res.t, res.m_true)
        err = 100.0 * np.abs(est.m - m_true) / m_true
        axes[1].plot(t, est.m, label=name)
        axes[2].semilogy(t, np.maximum(err, 1e-3), label=name)
        errors[name] = {"t": t.tolist(), "m_abs_err_pct": err.tolist()}
    axes[1].plot(res.t, res.m_true, "k--", label="truth")
    axes[1].set_ylim(0.0, 2.0 * float(np.max(res.m_true)))
    axes[1].set_ylabel("m [kg]")
    axes[1].legend(loc="right")
    axes[2].set_ylabel("|m error| [%]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="right")
    axes[2].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    report.data["fig5"] = errors
    return str(path)


def _fig6(res: Any, pid: Any, path: Path, report: PaperReport) -> str:
    """Fig. 6: the adaptive run's tracking, and its error beside the same moves PID only."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    axes[0].plot(res.t, res.r * 1e3, label="reference")
    axes[0].plot(res.t, res.y * 1e3, label="measured (adaptive)", alpha=0.8)
    axes[0].set_ylabel("position [mm]")
    axes[0].legend()
    axes[0].set_title("Fig. 6: tracking with adaptive compensation vs PID only")
    axes[1].plot(pid.t, pid.error * 1e6, label="PID only", color="tab:red", alpha=0.7)
    axes[1].plot(res.t, res.error * 1e6, label="PID + adaptive compensation", color="tab:blue")
    axes[1].set_ylabel("error [µm]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    report.data["fig6"] = {
        "rms_error_um": {
            "adaptive": float(np.sqrt(np.mean(res.error**2)) * 1e6),
            "pid_only": float(np.sqrt(np.mean(pid.error**2)) * 1e6),
        }
    }
    return str(path)


def regenerate(settings: Settings, out: Path, quick: bool = False) -> PaperReport:
    """Run every experiment and write figures, ``paper.json`` and ``paper.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    seeds = [1, 2] if quick else [1, 2, 3, 4, 5]
    report = PaperReport(table="")
    default = load_scenario("default")

    # 1 + 2: convergence and tracking on the default scenario (and the same moves PID only).
    base = run_scenario(settings, default)
    res = base.result
    pid_only = with_overrides(
        settings,
        compensation={"inertia": False, "viscous": False, "coulomb": False, "adaptive": False},
    )
    pid_res = run_scenario(pid_only, default).result
    report.files.append(_fig5(settings, res, out / "fig5_convergence.png", report))
    report.files.append(_fig6(res, pid_res, out / "fig6_tracking.png", report))

    # 3: estimator comparison under white and coloured noise.
    noise_cases = {
        "white 1 um": {"kind": "white", "sigma": 1e-6},
        "AR(1) 0.9, 1 um": {"kind": "ar1", "sigma": 1e-6, "ar1_pole": 0.9},
        "quantisation only": {"kind": "none", "sigma": 0.0},
    }
    comparison: dict[str, dict[str, dict[str, float]]] = {}
    for label, noise in noise_cases.items():
        acc: dict[str, list[tuple[float, float]]] = {}
        for seed in seeds:
            s = with_overrides(settings, noise=noise, rig={"seed": seed})
            errs = _final_errors(run_scenario(s, default))
            for name, e in errs.items():
                acc.setdefault(name, []).append((e["m_err_pct"], e["b_err_pct"]))
        comparison[label] = {
            name: {
                "m_err_pct_mean": float(np.mean([a for a, _ in v])),
                "m_err_pct_maxabs": float(np.max(np.abs([a for a, _ in v]))),
                "b_err_pct_mean": float(np.mean([b for _, b in v])),
                "b_err_pct_maxabs": float(np.max(np.abs([b for _, b in v]))),
            }
            for name, v in acc.items()
        }
    report.data["estimators"] = comparison

    # 4: compensation off / adaptive (from a 40 % wrong nominal model) / true-parameter feedforward.
    wrong = {"m": settings.plant.m * 0.6, "b": settings.plant.b * 0.6, "coulomb": 0.0}
    truth_model = {
        "m": settings.plant.m,
        "b": settings.plant.b,
        "coulomb": settings.plant.coulomb_pos,
    }
    cases = {
        "PID only": pid_only,
        "fixed feedforward, 40 % wrong model": with_overrides(
            settings, model=wrong, compensation={"adaptive": False}
        ),
        "adaptive (starts 40 % wrong)": with_overrides(
            settings, model=wrong, compensation={"adaptive": True}
        ),
        "true-parameter feedforward": with_overrides(
            settings, model=truth_model, compensation={"adaptive": False}
        ),
    }
    comp = {name: _rms(run_scenario(s, default)) for name, s in cases.items()}
    report.data["compensation_rms_error_m"] = comp

    # 5: payload step.
    step = run_scenario(settings, load_scenario("payload_step"))
    sres = step.result
    fig, ax = plt.subplots(figsize=(9, 4))
    for name, tr in sres.params.items():
        ax.plot(tr.k * sres.T, tr.m, label=name)
    ax.plot(sres.t, sres.m_true, "k--", label="truth")
    ax.set_ylim(0.0, 1.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("m [kg]")
    ax.set_title("Payload step 0.5 -> 0.8 kg, forgetting factor 0.98")
    ax.legend()
    fig.tight_layout()
    p = out / "payload_step.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    report.files.append(str(p))
    report.data["payload_step_final"] = _final_errors(step)

    lines = ["# vcmrig paper reproduction", "", f"seeds: {seeds}", ""]
    lines.append("## Estimators: final m / b error [%] (mean, max |.|)")
    lines.append("")
    lines.append("| noise | estimator | m mean | m max | b mean | b max |")
    lines.append("|---|---|---:|---:|---:|---:|")
    for label, per in comparison.items():
        for name, e in per.items():
            lines.append(
                f"| {label} | {name} | {e['m_err_pct_mean']:+.2f} | {e['m_err_pct_maxabs']:.2f} "
                f"| {e['b_err_pct_mean']:+.2f} | {e['b_err_pct_maxabs']:.2f} |"
            )
    lines += ["", "## Compensation: mean RMS tracking error per move", ""]
    lines.append("| case | RMS error [µm] | vs PID only |")
    lines.append("|---|---:|---:|")
    pid = comp["PID only"]
    for name, v in comp.items():
        lines.append(f"| {name} | {v * 1e6:.3f} | {pid / v:.1f}x |")
    lines += ["", "## Payload step: final error after the step [%]", ""]
    for name, e in report.data["payload_step_final"].items():
        lines.append(f"- {name}: m {e['m_err_pct']:+.2f} %, b {e['b_err_pct']:+.2f} %")
    report.table = "\n".join(lines)
    md = out / "paper.md"
    md.write_text(report.table + "\n")
    js = out / "paper.json"
    js.write_text(json.dumps(report.data, indent=2))
    report.files += [str(md), str(js)]
    return report
