"""Who had the machine's CPUs during a measured window: this process tree, the other processes, the hypervisor.

A benchmark on a shared VM measures the machine as much as the code. /proc/stat's first line counts every CPU's
time since boot by kind; its 8th field (steal) is the time the hypervisor gave this VM's virtual CPUs to other
tenants, which no process here sees as its own. Sampled at a window's start and end, together with the CPU
of this process and its descendants (/proc/<pid>/stat, including the children they reaped), it tells:

  tree    the CPU seconds of this process tree (split: this process, the fork server, its workers);
  others  the CPU the machine's other processes used (busy time minus the tree's);
  steal   the CPU the hypervisor took;
  idle    what nobody used,

each also as a share of the window's capacity (CPUs x wall). A window is "clean" when others + steal stay below
CLEAN of that capacity: a parallel side needs every CPU, so any of those takes from it directly. Linux only;
elsewhere sample() returns None and nothing is printed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

CLEAN = 0.05   # others + steal below this share of the window's capacity: a clean window
TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass
class Sample:
    wall: float                    # time.perf_counter()
    busy: int                      # /proc/stat ticks: user + nice + system + irq + softirq (guest is in user)
    steal: int
    idle: int                      # idle + iowait
    tree: dict[str, int]           # ticks of this tree: "this process", "fork server", "workers", "other"


def _stat(pid: str) -> tuple[int, int, int] | None:
    """(ppid, own ticks, reaped children's ticks) of a process, None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            fields = handle.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), int(fields[11]) + int(fields[12]), int(fields[13]) + int(fields[14])


def _tree(server_pid: int | None) -> dict[str, int]:
    """Ticks of this process and its descendants, by role (a process's reaped children count with it)."""
    stats = {pid: s for pid in os.listdir("/proc") if pid.isdigit() and (s := _stat(pid)) is not None}
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in stats.items():
        children.setdefault(ppid, []).append(int(pid))
    me = os.getpid()
    out = {"this process": 0, "fork server": 0, "workers": 0, "other": 0}

    def add(pid: int, role: str) -> None:
        _, own, reaped = stats.get(str(pid), (0, 0, 0))
        if pid == me:
            out["this process"] += own
            out["other"] += reaped   # children this process reaped (a spawned worker, a probe)
        elif pid == server_pid:
            out["fork server"] += own
            out["workers"] += reaped  # the server reaps the workers it forked
        else:
            out[role] += own + reaped
        for child in children.get(pid, []):
            add(child, "workers" if pid == server_pid or role == "workers" else role)

    add(me, "other")
    return out


def sample(server_pid: int | None = None) -> Sample | None:
    import time

    try:
        with open("/proc/stat") as handle:
            cpu = [int(x) for x in handle.readline().split()[1:]]
    except OSError:
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (cpu + [0] * 8)[:8]
    return Sample(time.perf_counter(), user + nice + system + irq + softirq, steal, idle + iowait,
                  _tree(server_pid))


def window(start: Sample | None, end: Sample | None) -> dict | None:
    """CPU seconds of the window by owner, and each as a share of its capacity (CPUs x wall)."""
    if start is None or end is None:
        return None
    wall = end.wall - start.wall
    tree = {k: (end.tree[k] - start.tree[k]) / TICK for k in end.tree}
    mine = sum(tree.values())
    busy, steal, idle = ((end.busy - start.busy) / TICK, (end.steal - start.steal) / TICK,
                         (end.idle - start.idle) / TICK)
    capacity = (os.cpu_count() or 1) * wall
    others = max(0.0, busy - mine)
    return {"wall": wall, "capacity": capacity, "tree": tree, "tree_total": mine, "others": others,
            "steal": steal, "idle": idle, "others_share": others / capacity, "steal_share": steal / capacity,
            "idle_share": idle / capacity, "clean": (others + steal) / capacity < CLEAN}


def describe(w: dict | None) -> str:
    """One line: the window's CPU by owner."""
    if w is None:
        return "machine: not measured (no /proc/stat)"
    split = ", ".join(f"{k} {v:.2f}" for k, v in w["tree"].items() if v or k == "this process")
    return (f"machine over the wall ({w['capacity']:.2f} cpu-s): this tree {w['tree_total']:.2f} ({split}), "
            f"others {w['others']:.2f} ({100 * w['others_share']:.0f} %), steal {w['steal']:.2f} "
            f"({100 * w['steal_share']:.0f} %), idle {100 * w['idle_share']:.0f} %"
            + ("" if w["clean"] else f"  [NOISY: others + steal >= {100 * CLEAN:.0f} %]"))


def side_environment(pythonpath: str | os.PathLike, **extra: str) -> dict[str, str]:
    """The environment of a bench's side process: this one's, its PYTHONPATH set, without PYTHONDONTWRITEBYTECODE.
    Why: an installed fmuq has its bytecode compiled (pip does at install, Python at a checkout's first import);
    a side process that compiles every module again at its start (shells on this machine set the variable)
    measures the compiler: 0.1 s of a wheel-loader side's preparation, 9 ms of it in start_workers alone, which
    only the parallel side pays."""
    env = {name: value for name, value in os.environ.items() if name != "PYTHONDONTWRITEBYTECODE"}
    return {**env, **extra, "PYTHONPATH": str(pythonpath)}
