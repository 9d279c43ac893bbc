"""python -m fmus.loader [--figure PATH] [--table PATH]: write the synthetic rack-stop table
(studies/data/rack_stop.csv) and the linkage figure (fmus/figures/wheel_loader.png) from the code."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .cycle import IMPACT_TIMES, rack_stop_mean_std, rack_stop_table
from .model import WheelLoader

ROOT = Path(__file__).resolve().parents[2]


def write_table(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    table = rack_stop_table()
    header = ("# synthetic rack-stop force of the wheel-loader cycle (fmus/loader/cycle.py, rack_stop_table): "
              "four sin^2 impacts of 0.12 s\ntime,mean,std")
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt=["%.2f", "%.6g", "%.6g"])
    return path


def _draw(ax, model: WheelLoader, t: float, color: str, label: str) -> None:
    st = model.analyse(t)
    q = st.q
    from .geometry import rot
    loc = model.local

    def world(body: int, key) -> np.ndarray:
        return q[3 * body:3 * body + 2] + rot(q[3 * body + 2]) @ np.asarray(loc[key])

    from .model import ARM, BUCKET, LEVER, LINK
    geo = model.geo
    A, B, D, E = (world(ARM, (k, ARM)) for k in ("A", "B", "D", "E"))
    K, tip = world(BUCKET, ("K", BUCKET)), world(BUCKET, ("tip", BUCKET))
    F, Gp = world(LEVER, ("F", LEVER)), world(LEVER, ("G", LEVER))
    C, H = np.asarray(geo.C), np.asarray(geo.H)
    beta = q[3 * BUCKET + 2]
    # bucket outline in its frame (origin B, x along the floor): back wall, floor, cutting edge, top
    outline = np.array([(-0.25, 0.95), (-0.35, 0.2), (-0.1, -0.45), (1.65, -0.45), (1.3, 0.35)])
    shell = B + outline @ rot(beta).T
    ax.plot(*shell.T, color=color, lw=1.5, label=label)
    ax.plot(*np.array([A, E, B]).T, color=color, lw=4, alpha=0.5)          # lift arm
    ax.plot(*np.array([A, D]).T, color=color, lw=4, alpha=0.5)
    ax.plot(*np.array([D, B]).T, color=color, lw=4, alpha=0.5)
    ax.plot(*np.array([F, E, Gp]).T, color=color, lw=3)                      # tilt lever
    ax.plot(*np.array([Gp, K]).T, color=color, lw=2)                         # tilt link
    ax.plot(*np.array([C, D]).T, color=color, lw=2, ls="--")                 # lift cylinder
    ax.plot(*np.array([H, F]).T, color=color, lw=2, ls=":")                  # tilt cylinder
    ax.plot(*np.array([A, B, C, D, E, F, Gp, H, K]).T, "o", color=color, ms=3)
    if label.startswith("racked"):
        for name, p in zip("ABCDEFGHK", (A, B, C, D, E, F, Gp, H, K)):
            ax.annotate(name, p, textcoords="offset points", xytext=(4, 4), fontsize=8)
        stop = world(ARM, ("stop", ARM))
        n = rot(q[3 * ARM + 2]) @ geo.stop_normal
        ax.annotate("", stop + 0.5 * n, stop, arrowprops=dict(arrowstyle="->", color="red"))
        ax.annotate("rack stop", stop + 0.5 * n, fontsize=7, color="red")
        ax.annotate("", tip + np.array([-0.6, 0.3]), tip, arrowprops=dict(arrowstyle="<-", color="green"))


def write_figure(path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = WheelLoader()
    t1 = IMPACT_TIMES[0]
    poses = [(t1 - 3.0, "tab:gray", "digging (floor flat)"), (t1 + 0.01, "tab:blue", "racked at the stop, 36 deg"),
             (t1 + 2.0, "tab:olive", "carry, 46 deg"), (t1 + 5.15, "tab:purple", "maximum lift, 61 deg"),
             (t1 + 6.75, "tab:orange", "dump at maximum lift, -45 deg")]
    fig = plt.figure(figsize=(13, 6.5))
    ax = fig.add_axes([0.04, 0.08, 0.5, 0.86])
    for t, color, label in poses:
        _draw(ax, model, t, color, label)
    # front wheel (tyre 29.5R25, ~1.9 m), rear wheel at the 3.7 m wheelbase, hitch midway
    for x in (0.0, -3.7):
        ax.add_patch(plt.Circle((x, 0.95), 0.95, fill=False, color="k", lw=0.8))
    ax.plot([-1.85], [1.2], "k+")
    ax.annotate("hitch", (-1.85, 1.2), fontsize=7)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.axhline(4.505, color="k", lw=0.4, ls=":")
    ax.annotate("B-pin 4505 mm", (2.6, 4.55), fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlim(-4.8, 4.6)
    ax.set_ylim(-0.3, 6.0)
    ax.set_xlabel("x [m] (front axle at 0)")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("980G-class Z-bar linkage (both sides lumped): poses of one pass", fontsize=9)

    res = model.simulate(100.0, 0.02, rack_stop=lambda s: float(rack_stop_mean_std(np.array([s]))[0][0]))
    t = res["time"]
    axes = [fig.add_axes([0.62, 0.72 - 0.215 * i, 0.36, 0.2]) for i in range(4)]
    axes[0].plot(t, res["B_height"], label="B-pin height [m]")
    axes[0].plot(t, res["bucket_angle"] / 20.0, label="bucket angle / 20 [deg]")
    axes[0].plot(t, res["payload"] / 5000.0, label="payload / 5 t")
    axes[1].plot(t, res["lift_length"], label="lift cylinder [m]")
    axes[1].plot(t, res["tilt_length"], label="tilt cylinder [m]")
    axes[2].plot(t, res["rack_stop_applied"] / 1e3, color="red", label="rack stop, mean [kN]")
    axes[3].plot(t, res["FBx"] / 1e3, label="FBx [kN]")
    axes[3].plot(t, res["FBy"] / 1e3, label="FBy [kN]")
    for a in axes:
        a.legend(fontsize=6, loc="upper right")
        a.tick_params(labelsize=7)
        a.set_xlim(0, 100)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("the synthetic cycle (mean rack-stop input)", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmus.loader", description=__doc__.splitlines()[0])
    parser.add_argument("--table", type=Path, default=ROOT / "studies" / "data" / "rack_stop.csv")
    parser.add_argument("--figure", type=Path, default=ROOT / "fmus" / "figures" / "wheel_loader.png")
    args = parser.parse_args(argv)
    print(write_table(args.table))
    print(write_figure(args.figure))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
