"""Ctrl-C at any moment: every long ``ttavo`` command interrupted at seeded random
moments (imports, compilation, running, writing; cache cold, warm or off) exits 130
with the one line ``interrupted``, leaves only whole files, and a resumed sweep or
tuning run gives the bytes of an uninterrupted one (``interrupt_harness``)."""

from __future__ import annotations

import os
import random
import subprocess
import sys

import pytest
from interrupt_harness import Command, check_command

# Moments per command, seeded and spread uniformly over its uninterrupted run. The
# issue's harness is 20 per command, the cache cold, warm and off in turn
# (TTAVO_INTERRUPT_MOMENTS=20: about 40 minutes of CPU, tune and paper being the long
# ones). The test suite interrupts each command at the moments of SUITE_MOMENTS, in
# one cache mode per moment, so that the three modes are all covered: warm for the
# commands whose compilation dominates (tune, paper), since a cold or uncached run of
# those costs a whole compilation more; the sweep early with a cold cache (imports or
# compilation) and late without one (running or writing). Each moment lies in the
# first 80 % of the run and is retried earlier if the run ends before it, so that it
# is sure to interrupt.
MOMENTS = int(os.environ.get("TTAVO_INTERRUPT_MOMENTS", "0")) or None
SUITE_MODES = {
    "sweep": ("cold", "off"),
    "tune": ("warm",),
    "paper": ("warm",),
    "bench": ("off",),
    "simulate": ("cold",),
    "avoid": ("off",),
}
SUITE_MOMENTS = {"sweep": [0.3, 0.8]}  # the others: one seeded moment

SWEEP = """
[sweep]
name = "tiny"
scenarios = 3
seed = 0
duration = 1.0
dt = 0.1
chunk_size = 2

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 5.0

[params]
heading_samples = 12
speed_samples = 3
boundary_samples = 8
depth_layers = 2

[[grid]]
planner = ["tta-vo", "basic-vo"]
"""

SCENARIO = """
planner = "tta-vo"
[scenario]
duration = 3.0
dt = 0.1
[usv]
position = [0.0, 0.0, 0.0]
[hrov]
position = [0.0, 0.0, -15.0]
route = [[0.0, 0.0], [100.0, 0.0]]
speed = 1.2
[[obstacle]]
length = 6.0
beam = 3.0
draft = 1.5
speed = 0.6
heading_deg = 180.0
position = [30.0, 0.0, 0.0]
"""

TUNE = """
[tune]
name = "tiny"
tune = ["weight_tracking", "release_threshold"]
steps = 2
batch_size = 2
train_scenarios = 2
validation_scenarios = 2
validate_every = 1
test_scenarios = 2
duration = 2.0
learning_rate = 0.2

[generator]
vessels = [1, 2]
cpa_time = [2.0, 4.0]
start_distance = 4.0

[params]
heading_samples = 12
speed_samples = 3
boundary_samples = 8
depth_layers = 2
tether_constraint = "soft"
"""

SWEEP_CMD = Command(
    "sweep",
    {"t.toml": SWEEP},
    ("sweep", "t.toml", "--out", "{out}", "--no-progress"),
    resume=("sweep", "t.toml", "--out", "{out}", "--no-progress", "--resume"),
    reproducible=("results.csv", "report.md"),
)
COMMANDS = {
    "sweep": SWEEP_CMD,
    "simulate": Command(
        "simulate",
        {"s.toml": SCENARIO},
        ("simulate", "s.toml", "--out", "{out}/t.npz", "--plot", "{out}/t.png"),
    ),
    "avoid": Command(
        "avoid",
        {"s.toml": SCENARIO},
        ("avoid", "s.toml", "--json", "--out", "{out}/r.npz", "--plot", "{out}/r.png"),
    ),
    "tune": Command(
        "tune",
        {"tune.toml": TUNE},
        ("tune", "tune.toml", "--out", "{out}", "--quiet"),
        resume=("tune", "tune.toml", "--out", "{out}", "--quiet", "--resume"),
        reproducible=("params.toml",),
    ),
    "bench": Command(
        "bench",
        {},
        ("bench", "--batches", "1", "--steps", "10", "--repeats", "1")
        + ("--numpy-scenarios", "1", "--save-json", "{out}/bench.json"),
    ),
    "paper": Command("paper", {}, ("paper", "--out", "{out}")),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_ctrl_c_at_any_moment(name, tmp_path):
    moments = random.Random(f"issue-23-{name}").random
    if MOMENTS:
        times = sorted(moments() for _ in range(MOMENTS))
        check_command(COMMANDS[name], tmp_path, times)
    else:
        times = SUITE_MOMENTS.get(name, [0.8 * moments()])
        check_command(
            COMMANDS[name], tmp_path, times, SUITE_MODES[name], retry_early=True
        )


# A Ctrl-C that comes after the work is done, during the interpreter's teardown (at
# 0.8 of a sweep's run on a loaded machine, say). Python's finalization resets the
# SIGINT handler it installed to SIG_DFL before it frees the modules, so such a
# signal used to kill the process silently (exit -2, nothing on stderr). The object
# below sends it from its __del__, which runs while the modules are freed.
LATE_SIGINT = """
import os, signal, time
from ttavo_jax.cli.launch import Guard

class SendsSigintWhenFreed:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)

keep = SendsSigintWhenFreed()
Guard().install().finish(0)
"""


def test_ctrl_c_during_teardown_after_the_work_is_done_exits_0():
    done = subprocess.run(
        [sys.executable, "-c", LATE_SIGINT], capture_output=True, text=True, timeout=60
    )
    assert (done.returncode, done.stderr) == (0, "")
