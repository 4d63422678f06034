"""Figures in the spirit of the paper's Figs. 8–13 (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from quadctl.recorder import FlightLog
from quadctl.sim.scenario import FlightRecord


class PlotUnavailable(RuntimeError):
    """No matplotlib: a companion computer's install leaves the plot extra out."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotUnavailable("figures need matplotlib: pip install 'quadctl[plot]'") from exc
    return plt


def require_plotting() -> None:
    """PlotUnavailable now, before a command's work, rather than after it."""
    _pyplot()


def scenario_figure(records: dict[str, FlightRecord], out_path: Path) -> Path:
    """Position vs reference, position errors, observer estimates and PWM for each controller."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 3, figsize=(15, 13), sharex=True)
    colors = {"ndo": "tab:red", "baseline": "tab:blue"}
    first = next(iter(records.values()))
    for i, axis in enumerate("xyz"):
        ax = axes[0, i]
        ax.plot(first.t_s, first.pos_ref_m[:, i], color="tab:green", label="reference", lw=1.5)
        for name, rec in records.items():
            ax.plot(rec.t_s, rec.pos_m[:, i], color=colors.get(name), label=name, lw=1)
        ax.set_ylabel(f"{axis} (m)")
        ax.set_title(f"position {axis}")
        ax = axes[1, i]
        for name, rec in records.items():
            ax.plot(
                rec.t_s,
                100 * (rec.pos_ref_m[:, i] - rec.pos_m[:, i]),
                color=colors.get(name),
                label=name,
                lw=1,
            )
        ax.set_ylabel(f"e_{axis} (cm)")
        ax.set_title(f"tracking error {axis}")
        ax = axes[2, i]
        ax.plot(first.t_s, first.dist_pos_true[:, i], color="k", lw=1.5, label="true d_p")
        if "ndo" in records:
            ax.plot(
                records["ndo"].t_s,
                records["ndo"].dist_pos_est[:, i],
                color="tab:red",
                lw=1,
                ls="--",
                label="NDO estimate",
            )
        ax.set_ylabel(f"d_{axis} (m/s²)")
        ax.set_title(f"disturbance {axis}")
    for name, rec in records.items():
        for j in range(3):
            axes[3, j].plot(
                rec.t_s, np.degrees(rec.euler_rad[:, j]), color=colors.get(name), lw=1, label=name
            )
            axes[3, j].plot(
                rec.t_s, np.degrees(rec.att_ref_rad[:, j]), color=colors.get(name), lw=0.8, ls=":"
            )
    for j, name in enumerate(("roll φ", "pitch θ", "yaw ψ")):
        axes[3, j].set_title(f"attitude {name} (dotted: reference)")
        axes[3, j].set_ylabel("deg")
        axes[3, j].set_xlabel("t (s)")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[2, 0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def pwm_figure(records: dict[str, FlightRecord], out_path: Path) -> Path:
    """Per-motor pulse widths (the paper's Fig. 13, in µs rather than N)."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        len(records), 1, figsize=(12, 3.2 * len(records)), sharex=True, squeeze=False
    )
    for ax, (name, rec) in zip(axes[:, 0], records.items(), strict=True):
        for m in range(rec.pwm_us.shape[1]):
            ax.plot(rec.t_s, rec.pwm_us[:, m], lw=0.8, label=f"motor {m + 1}")
        ax.set_title(f"{name}: motor pulse widths (eq. 82)")
        ax.set_ylabel("µs")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def flight_figure(log: FlightLog, out_path: Path) -> Path:
    """A flight from its MCAP: position vs reference, tracking error, observer, PWM sent."""
    plt = _pyplot()
    timing = log.topic("/timing")
    n = min(
        len(timing),
        len(log.topic("/state")),
        len(log.topic("/reference")),
        len(log.topic("/motors")),
    )
    t = np.array([r["t_s"] for r in timing[:n]])
    pos = np.array([r["pos_m"] for r in log.topic("/state")[:n]], dtype=float)
    ref = np.array([r["pos_m"] for r in log.topic("/reference")[:n]], dtype=float)
    dist = np.array([r["dist_pos_m_s2"] for r in log.topic("/observer")[:n]], dtype=float)
    pwm = np.array([r["pwm_sent_us"] for r in log.topic("/motors")[:n]], dtype=float)
    fig, axes = plt.subplots(4, 1, figsize=(12, 13), sharex=True)
    for i, axis in enumerate("xyz"):
        line = axes[0].plot(t, pos[:, i], lw=1, label=f"{axis}")[0]
        axes[0].plot(t, ref[:, i], lw=1, ls="--", color=line.get_color())
        axes[1].plot(t, 100 * (ref[:, i] - pos[:, i]), lw=1, label=f"e_{axis}")
        axes[2].plot(t, dist[:, i], lw=1, label=f"d̂_{axis}")
    for m in range(pwm.shape[1]):
        axes[3].plot(t, pwm[:, m], lw=0.8, label=f"motor {m + 1}")
    titles = ["position (solid) and reference (dashed), m", "tracking error, cm",
              "observer estimate d̂_p, m/s²", "pulse width sent, µs"]  # fmt: skip
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1].set_xlabel("t since daemon start (s)")
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def sweep_figure(results: list[Any], out_path: Path) -> Path:
    """Per scenario: tracking RMS and PWM step RMS of every flight (``quadctl sweep``)."""
    plt = _pyplot()
    names = list(dict.fromkeys(r.scenario for r in results))
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    for ax, key, scale, label in (
        (axes[0], "rms_m", 100.0, "tracking RMS (cm)"),
        (axes[1], "pwm_step_rms_us", 1.0, "PWM step RMS (µs)"),
    ):
        data = [[scale * getattr(r, key) for r in results if r.scenario == n and not r.failed]
                for n in names]  # fmt: skip
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names)  # (boxplot's labels= moved in 3.9)
        ax.set_ylabel(label)
        ax.tick_params(axis="x", rotation=30)
        ax.grid(alpha=0.3)
    failed = sum(1 for r in results if r.failed)
    fig.suptitle(f"quadctl sweep: {len(results)} flights, {failed} failed")
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def pareto_figure(study: Any, chosen: Any, out_path: Path) -> Path:
    """Every feasible trial, the front, the start and the chosen point (``quadctl tune``)."""
    from quadctl.tools.tune import feasible, pareto

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5))
    ok = feasible(study)
    ax.scatter([100 * t.values[0] for t in ok], [t.values[1] for t in ok], s=12,
               color="0.6", label="trials")  # fmt: skip
    front = pareto(study)
    ax.plot([100 * t.values[0] for t in front], [t.values[1] for t in front], "o-",
            color="tab:blue", label="Pareto front")  # fmt: skip
    start = study.trials[0]
    if start.values is not None:
        ax.scatter([100 * start.values[0]], [start.values[1]], marker="s", s=60,
                   color="tab:red", label="starting gains", zorder=3)  # fmt: skip
    ax.scatter([100 * chosen.values[0]], [chosen.values[1]], marker="*", s=160,
               color="tab:green", label=f"chosen (trial {chosen.number})", zorder=3)  # fmt: skip
    ax.set_xlabel("paper scenario tracking RMS (cm)")
    ax.set_ylabel("PWM step RMS under link timing and noise (µs)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path
