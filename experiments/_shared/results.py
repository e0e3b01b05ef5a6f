"""Shared by the table scripts: markdown tables, JSON written atomically, resumable records,
one section of experiments/RESULTS.md between markers, a QE-vs-time plot, a child process's
wall time and peak RSS."""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def replace_section(path: Path, name: str, text: str) -> None:
    """Put ``text`` between ``<!-- name -->`` and ``<!-- /name -->``, keeping other sections."""
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    block = f"{start}\n{text.rstrip()}\n{end}\n"
    old = path.read_text() if path.exists() else "# Results\n\n"
    if start in old and end in old:
        head, rest = old.split(start, 1)
        tail = rest.split(end, 1)[1].lstrip("\n")
        new = head + block + ("\n" + tail if tail else "")
    else:
        new = old.rstrip("\n") + "\n\n" + block
    write_text_atomic(path, new)


def peak_rss_gb(max_rss_kib: int) -> float:
    """``ru_maxrss`` (KiB on Linux) / 1e6: the unit of every peak RSS the benchmarks report."""
    return max_rss_kib / 1e6


def run_measured(
    command: list[str], env: dict, cwd: Path | None = None
) -> tuple[float, float, str]:
    """Run ``command`` in a new process (in ``cwd``, default this one's): its wall seconds, its
    own peak RSS (GB) and its stdout.

    The peak is the child's alone (``os.wait4``), not this process's. On a non-zero exit,
    stops this script with the tail of the child's stderr.
    """
    with tempfile.TemporaryFile("w+") as stdout, tempfile.TemporaryFile("w+") as stderr:
        start = time.perf_counter()
        child = subprocess.Popen(command, env=env, stdout=stdout, stderr=stderr, cwd=cwd)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        if os.waitstatus_to_exitcode(status) != 0:
            stderr.seek(0)
            sys.exit(f"{' '.join(command[:3])} ... failed:\n{stderr.read()[-3000:]}")
        stdout.seek(0)
        return wall, peak_rss_gb(usage.ru_maxrss), stdout.read()


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and a rename, so a crash never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table (no trailing blank line)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def load_records(path: Path, resume: bool, settings: dict) -> list[dict]:
    """The records of an earlier run of the same settings (``resume``), else an empty list.

    Raises:
      ValueError: ``resume`` and the file was written with other settings (mixing them would
        make a table of two different experiments).
    """
    if not resume or not path.exists():
        return []
    saved = json.loads(path.read_text())
    if saved.get("settings") != settings:
        raise ValueError(
            f"--resume: {path} was written with settings {saved.get('settings')}, not "
            f"{settings}; give the same options, or another --out, or drop --resume"
        )
    return list(saved["records"])


def save_records(path: Path, settings: dict, records: list[dict], **extra) -> None:
    """Write ``{settings, records, **extra}`` as JSON, atomically (called after every cloud)."""
    write_text_atomic(path, json.dumps(dict(settings=settings, records=records, **extra), indent=1))


def summarise(records: list[dict], methods) -> dict:
    """Per method: mean and std of ``qe`` and ``seconds``, fewest and most ``nodes``, run count."""
    out = {}
    for method in methods:
        rows = [r for r in records if r["method"] == method]
        if not rows:
            continue
        qe = np.array([r["qe"] for r in rows])
        sec = np.array([r["seconds"] for r in rows])
        out[method] = dict(
            qe_mean=float(qe.mean()),
            qe_std=float(qe.std()),
            s_mean=float(sec.mean()),
            s_std=float(sec.std()),
            nodes_min=int(min(r["nodes"] for r in rows)),
            nodes_max=int(max(r["nodes"] for r in rows)),
            n=len(rows),
        )
    return out


def downsample_records(cloud_name, cloud, method, search, downsample, target, seeds) -> list:
    """Records of a deterministic downsampler at ``target`` points: one parameter search, the
    QE of its points over ``cloud``, and per seed the time of one downsampling at the parameter
    (the runs repeat the timing only).

    ``search(cloud, target)`` returns a ``jaxgng.baselines.Downsampled``; ``downsample(cloud,
    *parameter)`` is the downsampler it searched (a scalar parameter is one argument).
    """
    import jaxgng

    found = search(cloud, target)
    qe = jaxgng.quantization_error(cloud, found.points)
    parameter = found.parameter if isinstance(found.parameter, tuple) else (found.parameter,)
    records = []
    for seed in seeds:
        start = time.perf_counter()
        downsample(cloud, *parameter)
        records.append(
            dict(
                cloud=cloud_name,
                points=len(cloud),
                method=method,
                seed=seed,
                seconds=time.perf_counter() - start,
                qe=qe,
                nodes=len(found.points),
                parameter=str(found.parameter),
                search_seconds=found.search_seconds,
            )
        )
    return records


def plot_qe_time(summary: dict, path: Path, xlabel: str = "time (s)") -> None:
    """Mean QE against mean time (log axes), one point with std bars per method, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method, s in summary.items():
        ax.errorbar(
            max(s["s_mean"], 1e-4),
            s["qe_mean"],
            xerr=s["s_std"],
            yerr=s["qe_std"],
            fmt="o",
            capsize=2,
            label=method,
        )
    ax.set_xscale("log")
    ax.set_yscale("log")  # a capped few-node map's QE is 10x the others'
    ax.set_xlabel(xlabel)
    ax.set_ylabel("quantization error (m, log)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def load_average() -> list:
    """The 1, 5 and 15 minute load averages ([] where /proc/loadavg is missing)."""
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:  # not Linux
        return []


def commit() -> str:
    """The short hash of the checkout's HEAD (with ``+`` when the tree has changes)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=False,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=False,
        ).stdout.strip()
    except OSError:
        return "unknown commit"
    return (head + ("+" if dirty else "")) or "unknown commit"


def provenance(command: str, load_at_start: list, seconds: float) -> str:
    """One line for a results section: the command, date, commit, machine, load and duration."""
    cores = os.cpu_count() or 0
    load = f"{load_at_start[0]:.1f} -> {load_average()[0]:.1f}" if load_at_start else "unknown"
    return (
        f"`{command}`: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, commit {commit()}, "
        f"{cores} CPU cores, load {load} (1-minute average, start -> end), "
        f"{seconds / 60:.0f} min"
    )
