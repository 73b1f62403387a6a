"""The warm renderer's thread settings (blender/render_server.py, lab/render.py): one
thread of Blender's task pool per render thread, and the Blender binary's argument."""

import json
import os
import subprocess
import sys

import pytest

from prs_mocap.lab.render import render_command
from tests.helpers import ROOT

# how many threads a process has once bpy is imported, and the CPUs it may then use
_PROBE = """
import json, os, sys
sys.path.insert(0, {blender!r})
import render_server
render_server._import_bpy({threads})
print(json.dumps([len(os.listdir("/proc/self/task")), sorted(os.sched_getaffinity(0))]))
"""


def _after_import(threads):
    code = _PROBE.format(blender=str(ROOT / "blender"), threads=threads)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs a process that may use two CPUs or more")
def test_one_thread_renderer_has_no_task_pool_workers():
    # bpy is the render extra `make test` installs: without it the probe fails, it does not skip
    n_auto, cpus_auto = _after_import(None)
    n_one, cpus_one = _after_import(1)
    assert n_one < n_auto                  # oneTBB started no worker for the other CPUs
    assert cpus_one == cpus_auto == sorted(os.sched_getaffinity(0))   # and the process keeps them


def test_blender_binary_gets_the_thread_count(tmp_path):
    exe = tmp_path / "blender"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    cmd = render_command(None, str(exe), ROOT / "blender" / "render_server.py", ["1"], threads=1)
    assert cmd[:4] == [str(exe), "-b", "--threads", "1"] and cmd[-2:] == ["--", "1"]
    assert "--threads" not in render_command(None, str(exe), ROOT / "blender" / "render_server.py")
