"""PNG figures (matplotlib, Agg backend) for simulations and the paper report."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from vcmrig.simulate import SimulationRun


def plot_simulation(run: SimulationRun, out_dir: Path) -> dict[str, str]:
    """Tracking, error/command and parameter-convergence figures of one run."""
    res = run.result
    t = res.t
    files: dict[str, str] = {}

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    axes[0].plot(t, res.r * 1e3, label="reference")
    axes[0].plot(t, res.y * 1e3, label="measured", alpha=0.8)
    axes[0].set_ylabel("position [mm]")
    axes[0].legend(loc="upper right")
    axes[1].plot(t, res.error * 1e6, color="C3")
    axes[1].set_ylabel("tracking error [µm]")
    pid = res.u_p + res.u_i + res.u_d
    ff = res.u_ff_inertia + res.u_ff_viscous + res.u_ff_coulomb
    axes[2].plot(t, res.u, label="applied u", color="k", lw=0.8)
    axes[2].plot(t, pid, label="PID part", alpha=0.7)
    axes[2].plot(t, ff, label="feedforward part", alpha=0.7)
    axes[2].set_ylabel("command [V]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="upper right")
    fig.suptitle(f"{run.scenario.name}: tracking")
    fig.tight_layout()
    p = out_dir / "tracking.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files["tracking_png"] = str(p)

    if res.params:
        fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
        truth = {
            "m": (res.t, res.m_true, "m [kg]"),
            "b": (res.t, res.b_true, "b [N s/m]"),
        }
        for name, tr in res.params.items():
            tt = tr.k * res.T
            axes[0, 0].plot(tt, tr.m, label=name)
            axes[0, 1].plot(tt, tr.b, label=name)
            axes[1, 0].plot(tt, tr.K, label=name)
            axes[1, 1].plot(tt, tr.Tm * 1e3, label=name)
        for ax, key in ((axes[0, 0], "m"), (axes[0, 1], "b")):
            tt, val, lab = truth[key]
            ax.plot(tt, val, "k--", label="truth")
            ax.set_ylabel(lab)
            finite = val[np.isfinite(val)]
            if finite.size:
                lo, hi = float(finite.min()), float(finite.max())
                ax.set_ylim(lo * 0.5, hi * 1.5)
        axes[1, 0].set_ylabel("K [m/(V s)]")
        axes[1, 1].set_ylabel("Tm [ms]")
        for ax in axes[1]:
            ax.set_xlabel("time [s]")
        axes[0, 0].legend(loc="upper right", fontsize=8)
        fig.suptitle(f"{run.scenario.name}: parameter convergence")
        fig.tight_layout()
        p = out_dir / "parameters.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files["parameters_png"] = str(p)
    return files
