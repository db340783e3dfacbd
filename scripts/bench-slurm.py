#!/usr/bin/env python3
"""Slurm overhead, measured: one batch (cross_random and free_space x N seeds, 40 runs by
default) on the local backend and then on a single-node Slurm cluster (scripts/slurm-up.sh), at
the same concurrency, against one data directory, in one run. Prints both wall times (submit to
done), the ratio, and whether every run's metrics are equal on the two backends.

    make release && python3 scripts/bench-slurm.py [--bin-dir dist] [--seeds 20] [--concurrency 2]
        [--runs-per-task 1,4]

With several --runs-per-task values (batches.slurm.runs_per_task) the Slurm batch runs once per
value, each against the same local run.

Needs root and apt-get where Slurm is not installed (slurm-up.sh installs it).
"""

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def hrl(bin_dir: Path, env: dict, *args: str) -> dict:
    out = subprocess.run([str(bin_dir / "hrl"), "--json", *args], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin-dir", type=Path, default=REPO / "dist",
                    help="directory with hrl-server, hrl and libmujoco (make release)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--concurrency", type=int, default=2)
    ap.add_argument("--tasks", default="cross_random,free_space")
    ap.add_argument("--library", default="gear150")
    ap.add_argument("--runs-per-task", default="1",
                    help="comma-separated batches.slurm.runs_per_task values, one Slurm batch each")
    args = ap.parse_args()
    bin_dir = args.bin_dir.resolve()
    packings = [int(k) for k in args.runs_per_task.split(",")]

    work = Path(tempfile.mkdtemp(prefix="hrl-bench-slurm-"))
    slurm_dir, data, shared = work / "slurm", work / "data", work / "shared"
    env = dict(os.environ, SLURM_TEST_PORTS=os.environ.get("SLURM_TEST_PORTS", "17817"))
    conf = subprocess.run([str(REPO / "scripts/slurm-up.sh"), str(slurm_dir)], env=env,
                          check=True, capture_output=True, text=True).stdout.strip()
    env["SLURM_CONF"] = conf
    server = None

    def start_server(runs_per_task: int):
        """An hrl-server on the data directory, packing runs_per_task runs per array task."""
        config = work / "server.json"
        config.write_text(json.dumps({"batches": {
            "max_concurrent_runs": args.concurrency,
            "slurm": {"shared_dir": str(shared), "max_concurrent_runs": args.concurrency,
                      "runs_per_task": runs_per_task}}}))
        proc = subprocess.Popen(
            [str(bin_dir / "hrl-server"), "--config", str(config), "--listen", "127.0.0.1:0",
             "--data-dir", str(data)],
            cwd=REPO, env=env, stdout=subprocess.PIPE,
            stderr=open(work / "server.log", "a"), text=True)
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"listening on (\S+)", line)
        if not m:
            raise RuntimeError(f"hrl-server did not start: {line!r}; see {work / 'server.log'}")
        env["HRL_SERVER"] = f"http://{m.group(1)}"
        for _ in range(100):
            if subprocess.run([str(bin_dir / "hrl"), "env", "list"], env=env,
                              capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        return proc

    def stop_server(proc):
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()

    def run_batch(backend: str, label: str):
        spec = work / f"{label}.json"
        spec.write_text(json.dumps({
            "name": f"bench-{label}", "library": args.library, "backend": backend,
            "grid": {"tasks": args.tasks.split(","), "seeds": args.seeds}}))
        started = time.monotonic()
        batch = hrl(bin_dir, env, "batch", "submit", str(spec))
        subprocess.run([str(bin_dir / "hrl"), "batch", "watch", batch["id"]], env=env,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.monotonic() - started
        runs = hrl(bin_dir, env, "batch", "results", batch["id"])["runs"]
        run_secs = sum(r["wall_secs"] for r in runs)
        print(f"{label}: {len(runs)} runs in {wall:.1f} s (sum of run wall times "
              f"{run_secs:.1f} s)", file=sys.stderr)
        return {(r["task"], r["seed"]): r["metrics"] for r in runs}, (label, len(runs), wall,
                                                                      run_secs)

    try:
        server = start_server(packings[0])
        local_metrics, local_row = run_batch("local", "local")
        rows, equal = [local_row], True
        for k in packings:
            if server is None:
                server = start_server(k)
            metrics, row = run_batch("slurm", f"slurm-k{k}")
            rows.append(row)
            equal = equal and metrics == local_metrics
            stop_server(server)
            server = None

        print("| backend | runs | wall s | sum of run wall s | / local |")
        print("|---|---|---|---|---|")
        for label, n, wall, run_secs in rows:
            print(f"| {label} | {n} | {wall:.1f} | {run_secs:.1f} | {wall / local_row[2]:.3f} |")
        print(f"\ntarget: slurm / local <= 1.1; concurrency {args.concurrency}; metrics equal on "
              f"every run: {equal}")
        return 0 if equal else 1
    finally:
        if server is not None:
            stop_server(server)
        subprocess.run([str(REPO / "scripts/slurm-down.sh"), str(slurm_dir)])


if __name__ == "__main__":
    sys.exit(main())
