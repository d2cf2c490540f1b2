"""Sinks: where the stream's frames and estimates go. `open_sink` turns a `--rerun` spec into one.

none                   nothing (NullSink)
spawn                  a native Rerun viewer, started by the SDK
save:PATH              an .rrd recording (open it with `rerun PATH`)
connect[:ADDR]         a running viewer or server; ADDR = PORT | HOST:PORT | rerun+http://HOST:PORT/proxy
serve[:HOST][:PORT]    the web viewer on http://HOST:PORT (default 127.0.0.1:9090: localhost only,
                       so a run does not expose the stream to the network); its gRPC proxy listens on
                       the same HOST, port 9876
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path

from streamer.config import ConfigError, VizConfig
from streamer.errors import InputError
from streamer.sinks.base import NullSink, Sink

__all__ = ["NullSink", "Sink", "open_sink", "parse_sink_spec"]

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
_CHOICES = "none, spawn, save:PATH, connect[:ADDR], serve[:HOST][:PORT]"


def _port(text: str, what: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise ConfigError(f"--rerun {what}: expected a port number 1-65535, got {text!r}")
    return int(text)


def _host_port(rest: str, what: str) -> tuple[str | None, int | None]:
    """'' → (None, None); 'PORT'; 'HOST'; 'HOST:PORT'; '[v6]' or '[v6]:PORT'."""
    if not rest:
        return None, None
    if rest.startswith("["):
        host, sep, tail = rest[1:].partition("]")
        if not sep or (tail and not tail.startswith(":")):
            raise ConfigError(f"--rerun {what}: bad address {rest!r}")
        return host, _port(tail[1:], what) if tail else None
    if rest.isdigit():
        return None, _port(rest, what)
    host, sep, port = rest.rpartition(":")
    if sep and ":" not in host:
        return host, _port(port, what)
    if ":" in rest:
        raise ConfigError(f"--rerun {what}: write an IPv6 address in brackets, e.g. [::1]:9090")
    return rest, None


def parse_sink_spec(spec: str) -> tuple[str, dict]:
    """Validate a `--rerun` value: returns (mode, options); raises ConfigError naming the valid choices."""
    spec = (spec or "none").strip()
    mode, sep, rest = spec.partition(":")
    if mode == "none" and not sep:
        return "none", {}
    if mode == "spawn" and not sep:
        return "spawn", {}
    if mode == "save":
        if not rest:
            raise ConfigError("--rerun save: needs a path, e.g. save:out/run.rrd")
        return "save", {"path": rest}
    if mode == "connect":
        if rest.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            return "connect", {"url": rest}
        host, port = _host_port(rest, "connect")
        return "connect", {
            "url": f"rerun+http://{_url_host(host or '127.0.0.1')}:{port or DEFAULT_GRPC_PORT}/proxy"
        }
    if mode == "serve":
        host, port = _host_port(rest, "serve")
        return "serve", {"bind": host or "127.0.0.1", "web_port": port or DEFAULT_WEB_PORT}
    raise ConfigError(f"--rerun: expected one of {_CHOICES}, got {spec!r}")


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _connectable(bind: str) -> str:
    """The address a local client uses to reach a server bound to `bind`."""
    return {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(bind, bind)


def _wait_listening(host: str, port: int, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log = getattr(proc, "log_file", None)
            err = ""
            if log is not None:
                log.seek(0)
                err = log.read().decode(errors="replace")
            raise ConfigError(
                f"--rerun serve: the rerun server exited ({proc.returncode}): {err.strip()[-400:]}"
            )
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise ConfigError(
        f"--rerun serve: the rerun server did not listen on {host}:{port} within {timeout:.0f} s"
    )


def _check_listening(url: str, timeout: float = 2.0) -> None:
    """A viewer to connect to must be there before the run starts, not found missing at its end."""
    parts = urllib.parse.urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or DEFAULT_GRPC_PORT
    try:
        with socket.create_connection((host, port), timeout):
            return
    except OSError:
        raise InputError(f"--rerun connect: no Rerun viewer listening at {_url_host(host)}:{port}; "
                         "start one with `rerun`") from None


def start_web_server(
    bind: str, web_port: int, grpc_port: int = DEFAULT_GRPC_PORT
) -> tuple[subprocess.Popen, str, str]:
    """Start `rerun --serve-web` bound to `bind` (the SDK's serve_grpc cannot choose the address).

    Returns (process, gRPC proxy URL for the SDK, the web viewer URL to open in a browser)."""
    cmd = [
        sys.executable,
        "-m",
        "rerun",
        "--serve-web",
        "--bind",
        bind,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        "--hide-welcome-screen",
    ]
    env = dict(os.environ)
    env.setdefault("RERUN_ANALYTICS", "0")
    # stderr to a file, not a pipe: nobody reads a pipe during a long run, and a full one blocks the server.
    log = tempfile.TemporaryFile()
    # A session of its own: `python -m rerun` runs the server as its child, and `stop_server` ends both.
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log, env=env,
                            start_new_session=True)
    proc.log_file = log  # type: ignore[attr-defined]
    host = _connectable(bind)
    try:
        _wait_listening(host, grpc_port, proc)
        _wait_listening(host, web_port, proc)
    except BaseException:
        stop_server(proc)
        raise
    grpc_url = f"rerun+http://{_url_host(host)}:{grpc_port}/proxy"
    web_url = f"http://{_url_host(host)}:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"
    return proc, grpc_url, web_url


def stop_server(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """Stop a server started in a session of its own, with every process in it: SIGTERM, then after
    `timeout` seconds SIGKILL."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            proc.poll()  # reaps the leader, which would otherwise stay in the group as a zombie
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)
    proc.wait()


def open_sink(
    spec: str,
    cfg: VizConfig | None = None,
    app_id: str = "artistream",
    recording_name: str | None = None,
    grpc_port: int = DEFAULT_GRPC_PORT,
    wait_on_close: bool | None = None,
) -> Sink:
    """A sink for a `--rerun` spec (see the module docstring). Rerun is imported only when needed.

    `serve` starts a web viewer server process that lives until the sink is closed; when
    `wait_on_close` (default: stdin is a terminal) closing waits for Ctrl-C so the viewer stays up.
    """
    mode, opts = parse_sink_spec(spec)
    if mode == "none":
        return NullSink()
    if mode == "connect":
        _check_listening(opts["url"])

    import rerun as rr

    from streamer.sinks.blueprint import default_blueprint
    from streamer.sinks.rerun_sink import RerunSink

    cfg = cfg or VizConfig()
    rec = rr.RecordingStream(app_id)
    blueprint = default_blueprint()
    server, message = None, None
    if mode == "save":
        path = Path(opts["path"])
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=blueprint)
        viewer = Path(sys.executable).with_name("rerun")
        viewer = viewer if viewer.exists() else "rerun"
        message = f"artistream: recording saved; open it with: {viewer} {path}"
    elif mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
    elif mode == "connect":
        rec.connect_grpc(opts["url"], default_blueprint=blueprint)
    else:  # serve
        server, grpc_url, web_url = start_web_server(opts["bind"], opts["web_port"], grpc_port)
        rec.connect_grpc(grpc_url, default_blueprint=blueprint)
        print(f"artistream: web viewer at {web_url}", file=sys.stderr)
        if wait_on_close is None:
            wait_on_close = sys.stdin is not None and sys.stdin.isatty()
    return RerunSink(
        rec,
        cfg,
        recording_name=recording_name,
        server=server,
        wait_on_close=bool(wait_on_close),
        on_close_message=message,
    )
