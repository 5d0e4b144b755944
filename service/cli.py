"""``artemis serve``: run the planner service under uvicorn.

Flags override ``ARTEMIS_*`` environment variables, which override the defaults. Without
``--bundle`` (or ``ARTEMIS_BUNDLE``) the shipped demo bundle is served. The bundle is checked
before uvicorn starts so that a missing or corrupt bundle ends with one clear line and exit
code 2; SIGTERM/SIGINT stop accepting, let in-flight requests finish within the grace period
and exit 0.
"""

from __future__ import annotations

import argparse
import errno
import importlib.util
import logging
import signal
import socket
import sys

from artemis.core.manifest import BundleError
from artemis.service.errors import BAD_BUNDLE
from artemis.service.execution import ExecutionError, resolve_execution
from artemis.service.loaded_bundle import load_bundle
from artemis.service.logging import LOGGER_NAME, configure_logging
from artemis.service.settings import ServiceSettings, add_setting_flags, settings_from_env

EXIT_BAD_BUNDLE = 2
EXIT_STARTUP_FAILED = 1


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
log = logging.getLogger(LOGGER_NAME)


def http_parser() -> str:
    """uvicorn's HTTP/1.1 parser: httptools (C, in the ``serve`` extras) where importable, else
    h11. Reading a 2.4 MB ``/plan`` body takes h11 ~6 ms more than a bare socket and
    httptools ~3 ms (``bench/results/http_floor_avx2.json``)."""
    return "httptools" if importlib.util.find_spec("httptools") is not None else "h11"


def _after_graceful_shutdown(signum: int, frame: object) -> None:
    """The signal was already handled by uvicorn's graceful shutdown: nothing left to do."""


def bind_listener(host: str, port: int) -> socket.socket:
    """The server's listening socket, bound before any onnxruntime session exists: a port that
    is taken ends start-up with one line instead of a bind error after warm-up (whose pool
    threads then abort the interpreter). uvicorn listens on it as given."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def listen_error(host: str, port: int, exc: OSError) -> str:
    """One line naming the address, what went wrong and what to do."""
    reason = (exc.strerror or str(exc)).lower()
    hint = {
        errno.EADDRINUSE: "another process serves there: stop it, or pick another port with "
        "--port N (ARTEMIS_PORT=N; PORT=N make serve) and point the client at it "
        "(--url or ARTEMIS_URL)",
        errno.EADDRNOTAVAIL: "this machine has no such address: use 127.0.0.1 or 0.0.0.0",
        errno.EACCES: "ports below 1024 need privileges: pick a port above 1024",
    }.get(exc.errno or 0, "check --host and --port")
    return f"cannot listen on {host}:{port}: {reason}; {hint}"


def build_parser() -> argparse.ArgumentParser:
    """``artemis serve``'s flags, one per setting in :data:`artemis.service.settings.FLAGS`."""
    p = argparse.ArgumentParser(
        prog="artemis serve", description="Serve an ARTEMIS bundle over HTTP."
    )
    add_setting_flags(p)
    return p


def resolve_settings(argv: list[str]) -> ServiceSettings:
    args = build_parser().parse_args(argv)
    return settings_from_env().with_overrides(**vars(args))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``artemis serve``; returns the process exit code."""
    import uvicorn

    from artemis.service.app import create_app

    try:
        settings = resolve_settings(list(sys.argv[1:] if argv is None else argv))
    except ValueError as exc:
        print(f"artemis serve: {exc}", file=sys.stderr)
        return EXIT_BAD_BUNDLE
    configure_logging(settings.log_level)
    try:
        bundle = load_bundle(settings.bundle_dir, verify=True)
    except BundleError as exc:
        hint = "" if settings.bundle else " (no --bundle given: this is the shipped demo bundle)"
        print(f"artemis serve: {BAD_BUNDLE}{hint}: {exc}", file=sys.stderr)
        return EXIT_BAD_BUNDLE
    try:
        resolve_execution(bundle.manifest.execution, settings.provider, settings.precision)
    except ExecutionError as exc:
        print(f"artemis serve: {exc}", file=sys.stderr)
        return EXIT_BAD_BUNDLE
    try:
        listener = bind_listener(settings.host, settings.port)
    except OSError as exc:
        print(f"artemis serve: {listen_error(settings.host, settings.port, exc)}", file=sys.stderr)
        return EXIT_STARTUP_FAILED
    fatal: list[str] = []
    server: uvicorn.Server | None = None

    def on_fatal(message: str) -> None:
        fatal.append(message)
        if server is not None:
            server.should_exit = True

    # The bundle was loaded and verified just above (for the one-line refusal): start-up takes
    # it as it is, without parsing or hashing it again.
    app = create_app(settings, on_fatal=on_fatal, bundle=bundle)
    parser = http_parser()
    log.info(f"HTTP parser: {parser}")
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        http=parser,
        # asyncio's loop wherever uvloop happens to be installed (the dev environment has it
        # through KServe's SDK): it did not pay here (bench/results/serving_stack.json), and
        # the image serves without it.
        loop="asyncio",
        access_log=False,
        log_config=None,
        timeout_graceful_shutdown=settings.shutdown_grace_s,
        lifespan="on",
    )
    server = uvicorn.Server(config)
    # uvicorn re-raises a caught SIGTERM/SIGINT after its graceful shutdown, under the
    # handlers that were installed before it; these no-ops make that a clean exit 0.
    previous = {sig: signal.signal(sig, _after_graceful_shutdown) for sig in STOP_SIGNALS}
    host, port = listener.getsockname()[:2]
    log.info(f"listening on http://{f'[{host}]' if ':' in host else host}:{port}")
    try:
        server.run(sockets=[listener])
    except SystemExit:
        pass  # uvicorn's exit when the lifespan start-up failed: reported below
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if fatal or not server.started:
        reason = fatal[0] if fatal else "start-up failed (see the log above)"
        print(f"artemis serve: {reason}", file=sys.stderr)
        return EXIT_BAD_BUNDLE if reason.startswith(BAD_BUNDLE) else EXIT_STARTUP_FAILED
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
