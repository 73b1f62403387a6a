"""A warm renderer: import bpy once, then render job after job read from stdin.

Run either as
    python blender/render_server.py [THREADS]                  (the bpy module)
    blender -b --factory-startup --python-exit-code 1 --python blender/render_server.py -- [THREADS]

THREADS (optional, >= 1): the threads of this renderer (default: Blender's automatic
choice, one per core), so that several renderers on one machine (one per Dask
worker) do not each claim every core.  Cycles renders with THREADS threads, and
Blender's own task pool (oneTBB: depsgraph evaluation, scene sync) has THREADS - 1
workers.  oneTBB's idle workers spin (sched_yield) between the short parallel
sections of each image: with one worker per other core, one-thread renders spent
a third of their CPU time there.  The Blender binary takes the count as its
``--threads`` argument (lab/render.py); the bpy module has no such argument, and
oneTBB sizes its pool from the CPUs the process may use when bpy is imported, so
the import runs on THREADS CPUs (_import_bpy).

Protocol (one line each way, UTF-8):
  server -> "render_server: ready <seconds to import bpy and the job modules>"
  client -> absolute path of a job file (blender/job.py schema)
  server -> the job's own log lines (render.log), then
            "render_server: done <exit code> <seconds>"  (exit codes as render_job.py)
An empty line or end of input stops the server.  Each job starts from Blender's
factory settings (render_job.run), so a job renders the same bytes here as in
a fresh process.  The server exits when its parent dies (a killed Dask worker
must not leave a renderer behind).
"""

import os
import sys
import threading
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)


def _exit_with_parent(parent, period_s=1.0):
    """Stop this process (even mid-render) once the process that started it is gone."""
    while True:
        time.sleep(period_s)
        if os.getppid() != parent:
            os._exit(1)


def _fixed_threads(render, threads):
    """Wrap render.configure so that every job's scene renders with ``threads`` threads."""
    configure = render.configure

    def configure_fixed(scene, job):
        configure(scene, job)
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads

    render.configure = configure_fixed


def _import_bpy(threads):
    """Import bpy (the module; a Blender binary has it already) with oneTBB's pool sized
    to ``threads``: the importing thread runs on ``threads`` of its CPUs meanwhile, then
    on all of them again (the threads started later inherit that)."""
    if threads and "bpy" not in sys.modules and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, cpus[:threads])
        try:
            import bpy  # noqa: F401
        finally:
            os.sched_setaffinity(0, cpus)
    import bpy  # noqa: F401,F811  (the start-up cost this server exists to pay once)


def serve(inp, out, threads=None):
    t0 = time.perf_counter()
    _import_bpy(threads)
    import render
    import render_job

    if threads:
        _fixed_threads(render, threads)
    out.write("render_server: ready %.3f\n" % (time.perf_counter() - t0))
    out.flush()
    for line in inp:
        path = line.strip()
        if not path:
            break
        t1 = time.perf_counter()
        try:
            code = render_job.main(["render_server", path])
        except Exception:  # a failing job must not take the warm process down
            sys.stderr.write(traceback.format_exc())
            sys.stderr.write(
                "render_job: error: %s\n" % traceback.format_exc().strip().splitlines()[-1]
            )
            code = 1
        sys.stderr.flush()
        out.write("render_server: done %d %.3f\n" % (code or 0, time.perf_counter() - t1))
        out.flush()
    return 0


if __name__ == "__main__":
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    sys.exit(serve(sys.stdin, sys.stdout, int(args[0]) if args else None))
