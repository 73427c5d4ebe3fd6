"""The ``uapose`` command line.

Each subcommand lives in its own module of this package and defines
``add_arguments(parser)`` and ``run(args) -> int``. Heavy imports (torch, bpy) happen inside
``run`` so that ``uapose --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import signal
import sys

# One OpenBLAS thread for numpy (set before numpy loads it; an explicit setting wins; worker processes inherit it).
# Our numpy linear algebra is on 3x3 to 6x6 matrices and thin batches, beside numba's and OpenCV's own threads on
# few cores: with a second BLAS thread, np.linalg.inv of a 4x4 took 3.8 ms instead of 3.8 us on this 2-core
# machine under load, and a tracked frame with tracked masks 43 against 36 ms (docs/speed.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# OpenCV likewise: its images here are crops and single frames, and the frame reader runs beside the pose step
# on the other core. With its thread pool the pose step's single-threaded sections (core/pose/observation.py:
# _single_thread_cv2) resized the pool three times a frame, each waiting for the reader's conversions
# (docs/speed.md).
os.environ.setdefault("OPENCV_FOR_THREADS_NUM", "1")

# subcommand -> (module in this package, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "make a short sequence, run UA-Pose and the baseline, write a report"),
    "synth": ("synth", "render a synthetic RGB-D test sequence with Blender"),
    "run": ("run", "estimate poses over a sequence (UA-Pose online loop)"),
    "eval": ("eval", "score a RUN folder against a sequence's ground truth"),
    "convert": ("convert", "write a sequence of any readable format as a SPEC folder or a BOP scene"),
    "batch": ("batch", "run many sequences as tasks on a Dask cluster (resumable; docs/batch.md)"),
    "generate": ("generate", "a mesh from one RGB image with no network weights (for --start generated)"),
    "bench": ("bench", "the development suite: full method, baseline and ablations"),
    "bench-render": ("bench_render", "benchmark the batched CPU rasteriser"),
    "bench-model": ("bench_model", "benchmark building the hybrid object model"),
    "bench-pose": ("bench_pose", "benchmark registration and tracking"),
    "bench-masks": ("bench_masks", "mask tracking from the first mask only: IoU and time per sequence"),
    "bench-speed": ("bench_speed", "whole runs timed side by side: run --model, the online run, the Open3D peer"),
    "bench-drift": ("bench_drift", "refine from the true pose again and again: how far the refiner walks, per term"),
    "bench-real": ("bench_real", "pose estimation on real YCB-Video frames (model-based and from 2 references)"),
    "ycbv-model": ("ycbv_model", "write a shared YCB scan moved into the YCB-Video object frame"),
    "scene": ("scene", "build a Blender results scene (.blend and a Workbench render) from a RUN"),
    "info": ("info", "version and RUN folder format of this engine (what the Blender add-on checks)"),
}


def _available() -> dict[str, tuple[str, str]]:
    return {
        name: (module, help_)
        for name, (module, help_) in COMMANDS.items()
        if importlib.util.find_spec(f"{__name__}.{module}") is not None
    }


def build_parser(only: str | None = None) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """The parser and the subcommand modules it uses.

    ``only``: give only this subcommand its arguments (the others are listed with their help line, which
    is all ``uapose --help`` and a mistyped command need). Importing every module to add its arguments
    cost about 0.5 s of each command's start-up (``synth`` alone pulls in trimesh; docs/speed.md).
    None: every subcommand, as a test of the whole command line wants.
    """
    parser = argparse.ArgumentParser(
        prog="uapose",
        description="UA-Pose: uncertainty-aware 6D pose estimation from partial references.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, (module_name, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only is None or name == only:
            module = importlib.import_module(f"{__name__}.{module_name}")
            module.add_arguments(p)
            modules[name] = module
    return parser, modules


def _command_in(argv: list[str]) -> str:
    """The subcommand named on the command line ("" when none is: the top-level help or an error)."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. The error policy of every subcommand lives here:

    - a user error (``core.errors.user_errors()``: a bad file, folder, argument or unit) prints one line
      ``uapose CMD: <file>: <problem>`` on stderr and returns 2 (argparse's own errors also exit 2);
    - Ctrl-C prints ``interrupted`` on stderr and returns 130 (``run`` first saves its RUN as interrupted);
    - anything else is a bug: its traceback is kept.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, modules = build_parser(only=_command_in(argv))
    args = parser.parse_args(argv)
    # Ctrl-C (the add-on's Stop sends SIGINT) must raise KeyboardInterrupt so the RUN is saved as interrupted.
    # A process started in the background of a non-interactive shell inherits SIGINT ignored, and Python
    # then never installs its handler: install it here.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if hasattr(signal, "SIGBREAK"):
        # Windows: the Blender add-on stops a run with CTRL_BREAK_EVENT (a console process group gets no
        # SIGINT from another process); treat it as Ctrl-C so the RUN is saved as interrupted.
        signal.signal(signal.SIGBREAK, signal.default_int_handler)
    if args.command is None:
        parser.print_help()
        return 2
    from ..core.errors import user_errors

    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print(f"uapose {args.command}: interrupted", file=sys.stderr)
        return 130
    except user_errors() as e:
        print(f"uapose {args.command}: {user_message(e)}", file=sys.stderr)
        return 2


def console_main() -> None:
    """The ``uapose`` command (and ``python -m uapose``): :func:`main`, then the process ends.

    Python's own teardown of a finished run (some 800 modules, numba's and LLVM's objects) took 0.1-0.15 s,
    4 per cent of a 120-frame ``run --model`` (docs/speed.md), and does nothing for us: when ``main`` has
    returned, every file we wrote is closed and every worker pool joined. So once stdout and stderr are
    flushed and the exit handlers have run, the process ends at once, unless a worker thread or a child
    process is still alive (Python would wait for those: then it exits as usual).
    """
    rc = main()
    import atexit
    import multiprocessing
    import threading

    busy = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if busy or multiprocessing.active_children():
        sys.exit(rc)
    atexit._run_exitfuncs()  # tqdm's monitor, logging's handlers, ...: what the teardown would have run first
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed pipe or stream: let Python report it as it would
        sys.exit(rc)
    os._exit(rc)


def user_message(e: BaseException) -> str:
    """One line for a user error; an OSError names its file (``[Errno 13] Permission denied: 'x'`` -> ``x: permission denied``)."""
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror.lower()}"
    return " ".join(str(e).split()) or type(e).__name__
