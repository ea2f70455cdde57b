"""`rvdslam view RUN_DIR`: open a finished run's Rerun recording (the `rerun_viewer` node's file).

Finds `RUN_DIR/viewer.rrd` (or the folder's other `.rrd` files), then starts the `rerun`
viewer of the installed rerun-sdk on it; `--web` serves the web viewer instead (also chosen,
with a note, on a machine without a display), `--print` and `--verify` check the file from the
shell (`rerun rrd print` / `rerun rrd verify`).
Exit 0 done, 2 no recording (or a bad argument), otherwise the viewer's exit code.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from urllib.parse import quote

import yaml

from rvdslam.runtime.exits import EXIT_USAGE

DEFAULT_FILE = "viewer.rrd"  # the rerun_viewer node's default `path` in `save` mode
# the viewer keeps its usage-data prompt and analytics off when CI is set
VIEWER_ENV = {"CI": "1", "RERUN_ANALYTICS": "0"}


def rerun_exe() -> str | None:
    """The `rerun` binary installed with the rerun-sdk package next to this Python."""
    return shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def viewer_nodes(run_dir: Path) -> list[tuple[str, dict]]:
    """(name, params) of the rerun_viewer nodes in a run folder's resolved graph.yaml."""
    try:
        graph = yaml.safe_load((run_dir / "graph.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return []
    nodes = graph.get("nodes") or {}
    return [
        (name, n.get("params") or {})
        for name, n in nodes.items()
        if isinstance(n, dict)
        and str(n.get("type", "")).split(":")[-1] in ("rerun_viewer", "RerunViewer")
    ]


def find_recordings(target: Path) -> tuple[list[Path], str | None]:
    """The .rrd files to open for a run folder or file, or ([], why not)."""
    if target.is_file():
        if target.suffix != ".rrd":
            return [], f"{target} is not a Rerun recording (.rrd)"
        return [target], None
    if not target.is_dir():
        return [], f"{target}: no such run folder or .rrd file"
    nodes = viewer_nodes(target)
    named = [target / str(p.get("path", DEFAULT_FILE)) for _, p in nodes]
    named = [p for p in named if p.is_file()]
    if named:
        return named, None
    if (target / DEFAULT_FILE).is_file():
        return [target / DEFAULT_FILE], None
    found = sorted(target.glob("*.rrd"))
    if found:
        return found, None
    if not nodes:
        why = (
            f"no Rerun recording in {target}: its graph has no rerun_viewer node. Add one, "
            "e.g. `viewer: {type: rerun_viewer, inputs: {frames: box/frames, poses: "
            "tracker/poses, mesh: mapper/mesh}}` (mode: save, the default, writes viewer.rrd "
            "into the run folder)"
        )
    else:
        modes = ", ".join(f"{n} (mode {p.get('mode', 'save')})" for n, p in nodes)
        why = (
            f"no Rerun recording in {target}: rerun_viewer node(s) {modes} saved none; only "
            "mode: save writes a file (spawn and serve stream to a live viewer), and it writes "
            "on the first message it receives"
        )
    return [], why


def has_display() -> bool:
    """Whether a native viewer window can open here (an X11 or Wayland display; always on
    macOS and Windows)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's page with the recording's gRPC address in its `url` parameter."""
    source = quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}/?url={source}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rvdslam view",
        description="Open a finished run's Rerun recording (written by a rerun_viewer node in "
        "mode: save, by default RUN_DIR/viewer.rrd) in the Rerun viewer.",
        epilog="Example: rvdslam view runs/default/20260101-120000  |  rvdslam view "
        "run/viewer.rrd --web  |  rvdslam view RUN_DIR --verify",
    )
    p.add_argument("target", type=Path, metavar="RUN_DIR", help="run folder or .rrd file")
    how = p.add_mutually_exclusive_group()
    how.add_argument(
        "--web", action="store_true", help="serve the web viewer instead of opening a window"
    )
    how.add_argument(
        "--print", action="store_true", help="print the recording's contents (rerun rrd print)"
    )
    how.add_argument(
        "--verify", action="store_true", help="check the recording loads (rerun rrd verify)"
    )
    p.add_argument(
        "--port", type=int, default=9090, help="with --web: the web viewer's HTTP port (9090)"
    )
    p.add_argument(
        "--grpc-port",
        type=int,
        default=9876,
        help="with --web: the gRPC port the page loads the recording from (9876)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="with --print: more detail")
    return p


def main(argv: list[str]) -> int:
    """Open a finished run's viewer recording."""
    args = build_parser().parse_args(argv)
    files, why = find_recordings(args.target)
    if not files:
        print(f"rvdslam view: {why}", file=sys.stderr)
        return EXIT_USAGE
    exe = rerun_exe()
    if exe is None:
        print(
            "rvdslam view: the `rerun` viewer was not found (pip install rerun-sdk)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    paths = [str(f) for f in files]
    if not (args.print or args.verify or args.web or has_display()):
        print(
            "rvdslam view: no display here ($DISPLAY and $WAYLAND_DISPLAY are unset), so no "
            "viewer window can open: serving the web viewer instead (open the address below in "
            "a browser; --web does this directly)",
            flush=True,
        )
        args.web = True
    if args.print:
        cmd = [exe, "rrd", "print", *(["-" + "v" * args.verbose] if args.verbose else []), *paths]
    elif args.verify:
        cmd = [exe, "rrd", "verify", *paths]
    elif args.web:
        cmd = [exe, "--serve-web", "--web-viewer-port", str(args.port)]
        cmd += ["--port", str(args.grpc_port), *paths]
        print(f"serving the web viewer on {web_url('localhost', args.port, args.grpc_port)}")
        print("(from another machine: this machine's address instead of localhost; Ctrl-C stops)")
        sys.stdout.flush()
    else:
        cmd = [exe, *paths]
    if not (args.print or args.verify):
        print("opening " + ", ".join(paths), flush=True)
    return run_viewer(cmd)


def run_viewer(cmd: list[str]) -> int:
    """Run the viewer until it exits; Ctrl-C or SIGTERM to us stops it too (by its PID), so a
    stopped `rvdslam view --web` never leaves a server behind."""
    # its own process group: the `rerun` script starts the viewer binary as a child of its own
    proc = subprocess.Popen(cmd, env={**os.environ, **VIEWER_ENV}, start_new_session=True)

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        os.killpg(proc.pid, signal.SIGTERM)  # the group we made for it: script and binary
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
