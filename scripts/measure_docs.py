"""Run what the docs show, time it, and write the output and the figure into the docs.

Every measured block of README.md and docs/*.md sits between ``<!-- begin generated: NAME -->`` and
``<!-- end generated: NAME -->`` and is written by this script only, so it cannot drift from what the
command prints. Each figure is first the CPU time of the measured process (user + system seconds, which
moves much less with the load of a shared machine than wall-clock time; one measurement), then its
wall-clock time with the conditions it was measured under: the date, the CPU count, the torch thread
count and the 1-minute load average (read from ``/proc/loadavg`` every 5 s during the run; it counts the
measured process itself, about 1 on a busy machine).

    python3 scripts/measure_docs.py quickstart      # bash scripts/quickstart.sh -> docs/quickstart.md, README.md
    python3 scripts/measure_docs.py example README.md Python --write readme-example
    python3 scripts/measure_docs.py example docs/quickstart.md "Other environments" --write pendulum-example

``quickstart`` runs ``bash scripts/quickstart.sh`` (in ``$SB3_QTOPT_VENV``, default ``.venv``) with its
default settings and rewrites the ``quickstart`` block of docs/quickstart.md (the table it printed and
its times) and the ``quickstart-time`` figure of README.md. ``example FILE SECTION`` runs the first
Python code block under the heading SECTION of FILE, as written, with ``$SB3_QTOPT_VENV/bin/python``
and prints its time; ``--write NAME`` also writes that sentence into the ``NAME`` block of FILE.
Standard library only.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The quickstart's settings the docs describe (scripts/quickstart.sh); other values are not written.
QUICKSTART_DEFAULTS = {"STEPS": "3000", "EVAL_FREQ": "1000", "SEED": "0"}


class LoadSampler(threading.Thread):
    """Samples the 1-minute load average every ``period`` seconds until stopped (Linux: /proc/loadavg)."""

    def __init__(self, period: float = 5.0):
        super().__init__(daemon=True)
        self.period = period
        self.samples: list[tuple[float, float]] = []
        self._stop_event = threading.Event()

    @staticmethod
    def read() -> float | None:
        try:
            return float(Path("/proc/loadavg").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            return None

    def run(self) -> None:
        while not self._stop_event.is_set():
            value = self.read()
            if value is not None:
                self.samples.append((time.monotonic(), value))
            self._stop_event.wait(self.period)

    def stop(self) -> None:
        self._stop_event.set()
        self.join()

    def summary(self, since: float | None = None) -> str:
        values = [value for stamp, value in self.samples if since is None or stamp >= since]
        if not values:
            return "load average not available"
        return f"1-min load average {sum(values) / len(values):.1f} on average ({min(values):.1f}-{max(values):.1f})"


def minutes(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 60} min {seconds % 60:02d} s"


def replace_block(path: Path, name: str, text: str, inline: bool = False) -> None:
    """Replace what lies between the ``begin generated: name`` and ``end generated: name`` markers of ``path``."""
    begin, end = f"<!-- begin generated: {name} -->", f"<!-- end generated: {name} -->"
    content = path.read_text()
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), flags=re.DOTALL)
    if len(pattern.findall(content)) != 1:
        raise SystemExit(f"{path}: expected exactly one block {begin} ... {end}")
    body = text if inline else f"\n{text.strip()}\n"
    path.write_text(pattern.sub(lambda _: begin + body + end, content))
    print(f"wrote the {name!r} block of {path.relative_to(ROOT)}")


def venv() -> Path:
    return ROOT / os.environ.get("SB3_QTOPT_VENV", ".venv")


def run_streaming(command: list[str], env: dict[str, str], marker: str | None = None) -> tuple[int, list[str], float | None]:
    """Run ``command``, echo and collect its output lines; return the exit code, the lines and when ``marker`` appeared."""
    marker_time = None
    lines: list[str] = []
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert process.stdout is not None
    for line in process.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line.rstrip("\n"))
        if marker is not None and marker_time is None and line.startswith(marker):
            marker_time = time.monotonic()
    return process.wait(), lines, marker_time


def conditions(threads: str, load: str, background: float | None) -> str:
    date = datetime.date.today().isoformat()
    before = f", {background:.1f} in the minute before the start" if background is not None else ""
    return f"{date}, {os.cpu_count()} CPU cores, {threads}, {load}{before}"


def quickstart(args: argparse.Namespace) -> None:
    changed = {
        key: os.environ[key]
        for key in QUICKSTART_DEFAULTS
        if os.environ.get(key, QUICKSTART_DEFAULTS[key]) != QUICKSTART_DEFAULTS[key]
    }
    fresh = not (venv() / "bin" / "python").exists()
    background = LoadSampler.read()
    sampler = LoadSampler()
    sampler.start()
    start = time.monotonic()
    code, lines, train_start = run_streaming(["bash", "scripts/quickstart.sh"], dict(os.environ), marker="Training QtOpt")
    total = time.monotonic() - start
    sampler.stop()
    if code != 0:
        raise SystemExit(f"scripts/quickstart.sh failed with exit code {code}")
    header = next(i for i, line in enumerate(lines) if line.lstrip().startswith("steps") and "return" in line)
    table = []
    for line in lines[header:]:
        if not line.strip():
            break
        table.append(line)
    timing = next(line for line in lines if line.startswith("Training and evaluation took"))
    match = re.match(
        r"Training and evaluation took (\d+) min (\d+) s of CPU time \((\d+) min (\d+) s wall clock\) with (\d+) torch thread",
        timing,
    )
    setup = re.search(r"setting up the venv took (\d+) min (\d+) s", timing)
    assert match is not None and setup is not None, timing
    cpu_s = 60 * int(match.group(1)) + int(match.group(2))
    train_s = 60 * int(match.group(3)) + int(match.group(4))
    setup_s = 60 * int(setup.group(1)) + int(setup.group(2))
    threads = int(match.group(5))
    load = sampler.summary(since=train_start)
    where = conditions(
        f"{threads} torch thread{'s' if threads > 1 else ''} (`NUM_THREADS={threads}`)",
        load + " during the training",
        background,
    )
    venv_note = "setting up a fresh venv" if fresh else "checking the existing venv"
    print(
        f"\nquickstart: training and evaluation {minutes(cpu_s)} of CPU time, {minutes(train_s)} wall clock;"
        f" {venv_note} {minutes(setup_s)}, total {minutes(total)}; {where}"
    )
    if changed:
        print(f"not writing the docs: they describe the default run, and {changed} differ")
        return
    if args.dry_run:
        return
    block = (
        f"Measured once with `python3 scripts/measure_docs.py quickstart` ({where}): the training and\n"
        f"evaluation took {minutes(cpu_s)} of CPU time ({minutes(train_s)} wall clock), {venv_note}\n"
        f"{minutes(setup_s)}; the run printed\n\n"
        "```\n" + "\n".join(table) + "\n```\n"
    )
    replace_block(ROOT / "docs" / "quickstart.md", "quickstart", block)
    # The README states CPU time only (one run's wall-clock time moves with the load: docs/quickstart.md has it)
    readme_figure = (
        f"{minutes(cpu_s)} of CPU time with 1 torch thread (one run, {datetime.date.today().isoformat()}, on 2 CPU"
        " cores; its wall-clock time and the load: [docs/quickstart.md](docs/quickstart.md))"
    )
    if os.cpu_count() == 2 and threads == 1:
        replace_block(ROOT / "README.md", "quickstart-time", readme_figure, inline=True)
    else:
        print("not writing README.md: its figure is for 2 CPU cores and 1 torch thread")


def python_block(path: Path, section: str) -> str:
    """The first ```python block after the Markdown heading ``section`` of ``path``."""
    content = path.read_text()
    heading = re.search(rf"^#+ {re.escape(section)}\s*$", content, flags=re.MULTILINE)
    if heading is None:
        raise SystemExit(f"{path}: no heading {section!r}")
    block = re.search(r"^```python\n(.*?)^```", content[heading.end() :], flags=re.MULTILINE | re.DOTALL)
    if block is None:
        raise SystemExit(f"{path}: no python block under {section!r}")
    return block.group(1)


def example(args: argparse.Namespace) -> None:
    path = (ROOT / args.file).resolve()
    code = python_block(path, args.section)
    python = venv() / "bin" / "python"
    with tempfile.TemporaryDirectory() as folder:
        script = Path(folder) / "example.py"
        script.write_text(code)
        background = LoadSampler.read()
        sampler = LoadSampler()
        sampler.start()
        start = time.monotonic()
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        # Run from an empty folder, as a user would from anywhere; files it saves land there
        process = subprocess.run([str(python), str(script)], cwd=folder, check=False)
        wall = time.monotonic() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - children.ru_utime) + (after.ru_stime - children.ru_stime)
        sampler.stop()
    if process.returncode != 0:
        raise SystemExit(f"the example failed with exit code {process.returncode}")
    set_threads = re.search(r"set_num_threads\((\d+)\)", code)
    threads = f"{set_threads.group(1)} torch thread(s), set by the example" if set_threads else "torch's default threads"
    where = conditions(threads, sampler.summary(), background)
    command = f'`python3 scripts/measure_docs.py example {args.file} "{args.section}"`'
    if path.name == "README.md":  # the README states CPU time only: one run's wall-clock time moves with the load
        machine = f"{datetime.date.today().isoformat()}, {os.cpu_count()} CPU cores, {threads}"
        sentence = f"{minutes(cpu)} of CPU time ({machine}; one run; {command})"
    else:
        sentence = f"{minutes(cpu)} of CPU time (one run; {minutes(wall)} wall clock, {where}; {command})"
    print(f"\nexample {args.file} / {args.section}: {sentence}")
    if args.write and not args.dry_run:
        replace_block(path, args.write, sentence, inline=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dry-run", action="store_true", help="measure and print, write nothing")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("quickstart", help="run scripts/quickstart.sh, write docs/quickstart.md and README.md")
    example_parser = commands.add_parser("example", help="run and time the first python block under a heading")
    example_parser.add_argument("file")
    example_parser.add_argument("section")
    example_parser.add_argument("--write", metavar="NAME", help="write the time into the NAME block of FILE")
    args = parser.parse_args()
    {"quickstart": quickstart, "example": example}[args.command](args)


if __name__ == "__main__":
    main()
