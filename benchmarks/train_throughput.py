"""Where training time goes: wall seconds per season against the crop model's own cost, base code against new.

Each run trains the learning-curve benchmark's exact config (``benchmark_config(agent, site, seed)``: the lab
recipe, 2 environment workers, 1 torch thread) for its demonstration seasons and then ``--seasons`` more, in a
process of its own; the measured window is those last seasons. Old and new code run interleaved in one
benchmark run: the base commit is checked out as a git worktree (``/tmp/lmag-base-<rev>``) and imported
from there, so the speed-up is a ratio of two runs on one machine at one time.

CPU seconds come from ``/proc/<pid>/stat`` (utime + stime), sampled every 0.2 s for every process below the
training process: the environment workers, the ``dscsm048`` DSSAT servers, and the greedy-evaluation process
where the code has one (its CPU counts as the learner's: in the base code that work runs in the learner). The
learner's own CPU is its ``getrusage(RUSAGE_SELF)``. A process's last 0.2 s before it exits can be missed:
``unaccounted_cpu_s`` (the whole run's ``RUSAGE_CHILDREN`` minus its sampled parts) says how much.

* env floor = (workers' CPU + DSSAT CPU) / cores: the time the crop model alone would take on this machine;
* ratio = wall / floor: 1 would be training bound by DSSAT alone.

Run it alone on the machine: two runs sharing 2 cores halve each other (the load average is printed and kept).

    python benchmarks/train_throughput.py                          # mlp and lm, base 91c4a10 vs this tree
    python benchmarks/train_throughput.py --agents mlp --seasons 20 --rounds 2

Writes ``results/throughput/train_throughput.csv`` (one row per run) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

from lmag_core.report import commit_stamp, short_commit

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "throughput" / "train_throughput.csv"
BASE = "91c4a10"  # main before the learner overlapped DSSAT (issue: training bound by DSSAT)
TICK = os.sysconf("SC_CLK_TCK")
EVALUATOR = re.compile(r"-m lmag_core(\.training)?\.evaluator\b")  # the greedy-evaluation process, either layout
COLUMNS = ("agent", "code", "seasons", "wall_s", "learner_cpu_s", "env_cpu_s", "dssat_cpu_s", "floor_s", "ratio",
           "s_per_season", "evaluator_cpu_s", "unaccounted_cpu_s", "loadavg_before", "commit", "cpu_model")

# The training process: the benchmark's config, its demonstrations, then the measured window.
DRIVER = r"""
import json, os, resource, sys, tempfile, time
root, agent, site, seed, seasons = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
sys.path.insert(0, os.path.join(root, "benchmarks"))
import lmag_core
assert os.path.realpath(lmag_core.__file__).startswith(os.path.realpath(root)), lmag_core.__file__
from learning_curves import benchmark_config
try:
    from lmag_core.training.loop import train
except ImportError:  # code from before lmag_core's sub-packages: training was one module
    from lmag_core.training import train
config = benchmark_config(agent, site, seed)
config = config.replace(episodes=config.demo_seasons + seasons)
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
mark = {}
def callback(event, row):
    if event == "episode" and row["episode"] + 1 == config.demo_seasons:
        mark.update(t=time.time(), cpu=cpu())
        print("WINDOW", json.dumps(mark), flush=True)
    return False
train(config, os.path.join(tempfile.mkdtemp(), "run"), progress=False, callback=callback)
print("RESULT", json.dumps({"t0": mark["t"], "t1": time.time(), "learner_cpu_s": cpu() - mark["cpu"],
                            "learner_total_cpu_s": cpu()}), flush=True)
"""


def proc_table() -> dict[int, tuple[int, str, float]]:
    """pid -> (ppid, comm, own CPU seconds) of every process now."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            text = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        comm = text[text.index("(") + 1: text.rindex(")")]
        fields = text[text.rindex(")") + 2:].split()
        table[int(entry)] = (int(fields[1]), comm, (int(fields[11]) + int(fields[12])) / TICK)
    return table


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


class Sampler(threading.Thread):
    """Samples the CPU of every descendant of ``root_pid`` until stopped: pid -> [(time, cpu_s)], kind."""

    def __init__(self, root_pid: int, every_s: float = 0.2) -> None:
        super().__init__(daemon=True)
        self.root_pid, self.every_s = root_pid, every_s
        self.series: dict[int, list[tuple[float, float]]] = {}
        self.kind: dict[int, str] = {}
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.is_set():
            now, table = time.time(), proc_table()
            below, frontier = set(), [self.root_pid]
            children: dict[int, list[int]] = {}
            for pid, (ppid, _, _) in table.items():
                children.setdefault(ppid, []).append(pid)
            while frontier:
                for child in children.get(frontier.pop(), []):
                    below.add(child)
                    frontier.append(child)
            for pid in below:
                if pid not in self.kind:
                    comm = table[pid][1]
                    self.kind[pid] = ("dssat" if comm.startswith("dscsm") else
                                      "evaluator" if EVALUATOR.search(cmdline(pid)) else "env")
                self.series.setdefault(pid, []).append((now, table[pid][2]))
            self.stopped.wait(self.every_s)

    def window(self, t0: float) -> dict[str, float]:
        """CPU seconds per kind from ``t0`` to each process's last sample."""
        out = {"env": 0.0, "dssat": 0.0, "evaluator": 0.0}
        for pid, series in self.series.items():
            before = [cpu for t, cpu in series if t <= t0]
            out[self.kind[pid]] += series[-1][1] - (before[-1] if before else 0.0)
        return out


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def measure(code_root: Path, agent: str, site: str, seed: int, seasons: int) -> dict:
    """One training process of ``code_root``'s code; its window's wall and CPU seconds."""
    loadavg = float(Path("/proc/loadavg").read_text().split()[0])
    env = {**os.environ, "PYTHONPATH": str(code_root), "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    before = children_cpu()
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(code_root), agent, site, str(seed), str(seasons)],
                            stdout=subprocess.PIPE, text=True, env=env, cwd=code_root)
    sampler = Sampler(proc.pid)
    sampler.start()
    lines = proc.stdout.read().splitlines()
    proc.wait()
    sampler.stopped.set()
    sampler.join()
    if proc.returncode:
        raise SystemExit(f"the {code_root} run of {agent} failed (exit {proc.returncode})")
    result = json.loads(next(line for line in lines if line.startswith("RESULT "))[7:])
    parts = sampler.window(result["t0"])
    whole = sampler.window(0.0)  # the whole run, demonstrations included: what RUSAGE_CHILDREN covers
    missed = children_cpu() - before - result["learner_total_cpu_s"] - sum(whole.values())
    wall = result["t1"] - result["t0"]
    learner = result["learner_cpu_s"] + parts["evaluator"]
    floor = (parts["env"] + parts["dssat"]) / os.cpu_count()
    return {"seasons": seasons, "wall_s": wall, "learner_cpu_s": learner, "env_cpu_s": parts["env"],
            "dssat_cpu_s": parts["dssat"], "floor_s": floor, "ratio": wall / floor, "s_per_season": wall / seasons,
            "evaluator_cpu_s": parts["evaluator"], "unaccounted_cpu_s": missed, "loadavg_before": loadavg}


def worktree(rev: str) -> Path:
    path = Path(f"/tmp/lmag-base-{rev}")
    if not (path / "lmag_core").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), rev], check=True,
                       capture_output=True)
    return path


def commit_of(path: Path) -> str:
    return short_commit(commit_stamp(path))


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", default="mlp,lm", help="comma-separated: mlp, lm")
    p.add_argument("--site", default="florida-1982")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seasons", type=int, default=40, help="measured seasons after the demonstrations")
    p.add_argument("--rounds", type=int, default=1, help="base/new pairs per agent (the order alternates)")
    p.add_argument("--base", default=BASE, help="the commit to compare with")
    p.add_argument("--out", type=Path, default=OUT, help=f"the CSV written (default {OUT.relative_to(ROOT)})")
    args = p.parse_args()
    import pandas as pd

    codes = {"base": worktree(args.base), "new": ROOT}
    rows = []
    for agent in args.agents.split(","):
        for r in range(args.rounds):
            for code in (("base", "new") if r % 2 == 0 else ("new", "base")):
                row = {"agent": agent, "code": code, **measure(codes[code], agent, args.site, args.seed, args.seasons),
                       "commit": commit_of(codes[code]), "cpu_model": cpu_model()}
                rows.append(row)
                print(f"{agent} {code}: {row['s_per_season']:.2f} s/season, ratio {row['ratio']:.2f} "
                      f"(load before {row['loadavg_before']:.2f})", flush=True)
    table = pd.DataFrame(rows)[list(COLUMNS)]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False, float_format="%.3f")
    print(table.drop(columns=["cpu_model"]).to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    for agent, group in table.groupby("agent", sort=False):
        base = group[group["code"] == "base"]["s_per_season"].median()
        new = group[group["code"] == "new"]["s_per_season"].median()
        print(f"{agent}: s/season base {base:.2f} -> new {new:.2f} (new/base {new / base:.2f}); ratio wall/floor "
              f"base {group[group['code'] == 'base']['ratio'].median():.2f} -> new "
              f"{group[group['code'] == 'new']['ratio'].median():.2f}")
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; {args.out}")


if __name__ == "__main__":
    main()
