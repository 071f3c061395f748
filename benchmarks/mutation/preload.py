"""A pytest runner that keeps the third-party imports loaded between mutants.

Every mutant of a Cosmic Ray session runs the same pytest selection in a fresh interpreter, and
about 2 s of each run is spent importing numpy, scipy, CasADi, pydantic and pytest itself before
the first test starts. This module removes that cost without sharing any state of the library:

* ``serve SOCKET`` imports those third-party packages once (never ``uavtrack`` or the tests) and
  waits on a Unix socket. For each request it forks; the child imports the (mutated) library and
  the tests from scratch, runs ``pytest.main`` and exits with pytest's code.
* ``run SOCKET -- ARGS`` is the test command Cosmic Ray calls: it sends ARGS, waits for the exit
  code and exits with it. If it is killed (Cosmic Ray's per-mutant time limit), the server sees
  the connection close and kills the child's process group. Without a server it runs pytest in
  its own interpreter, so a session never depends on the server for its verdicts.

Used by ``run.py --preload``; not part of the library.
"""
from __future__ import annotations

import json
import os
import select
import signal
import socket
import sys
import tempfile

PRELOADED = ("numpy", "scipy.linalg", "scipy.stats", "scipy.special", "scipy.optimize", "casadi", "pydantic",
             "pytest", "_pytest.python", "_pytest.runner")


def _run_pytest(args: list[str]) -> int:
    import pytest
    return int(pytest.main(args))


OUTPUT_TAIL = 4000   # bytes of the child's output passed back (Cosmic Ray stores it with the result)


def _child(args: list[str], cwd: str, log: int) -> None:
    os.setpgrp()                                   # its own group: a time-out kills everything it started
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.chdir(cwd)
    sys.path[0] = cwd                              # as ``python -m pytest`` run in ``cwd`` has it
    code = 3
    try:
        code = _run_pytest(args)
    finally:
        os._exit(code)


def serve(path: str) -> None:
    import importlib
    for name in PRELOADED:
        importlib.import_module(name)
    assert not any(m == "uavtrack" or m.startswith(("uavtrack.", "tests")) for m in sys.modules)
    if os.path.exists(path):
        os.unlink(path)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(1)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        while True:
            conn, _ = server.accept()
            with conn:
                _handle(conn, server)
    finally:
        server.close()
        if os.path.exists(path):
            os.unlink(path)


def _handle(conn: socket.socket, server: socket.socket) -> None:
    request = json.loads(conn.makefile("r").readline())
    with tempfile.TemporaryFile() as log:
        pid = os.fork()
        if pid == 0:
            server.close()
            conn.close()
            _child(request["args"], request["cwd"], log.fileno())
        _wait(pid, conn, log)


def _wait(pid: int, conn: socket.socket, log) -> None:
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            log.seek(max(log.seek(0, os.SEEK_END) - OUTPUT_TAIL, 0))
            try:
                conn.sendall(f"{code}\n".encode() + log.read())
            except OSError:
                pass
            return
        readable, _, _ = select.select([conn], [], [], 0.05)
        if readable and not conn.recv(1, socket.MSG_PEEK):      # the client is gone: time-out
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:                          # not yet its own group leader
                os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return


def run(path: str, args: list[str]) -> int:
    try:
        client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        client.connect(path)
    except OSError:
        sys.path[0] = os.getcwd()
        return _run_pytest(args)
    with client:
        client.sendall((json.dumps({"args": args, "cwd": os.getcwd()}) + "\n").encode())
        stream = client.makefile("rb")
        reply = stream.readline().decode().strip()
        output = stream.read()
    sys.stdout.buffer.write(output)
    sys.stdout.flush()
    if not reply:                                                # the server died: run here
        sys.path[0] = os.getcwd()
        return _run_pytest(args)
    code = int(reply)
    return code if code >= 0 else 128 - code


def main(argv: list[str]) -> int:
    if len(argv) >= 2 and argv[0] == "serve":
        serve(argv[1])
        return 0
    if len(argv) >= 3 and argv[0] == "run" and argv[2] == "--":
        return run(argv[1], argv[3:])
    print("usage: preload.py serve SOCKET | preload.py run SOCKET -- PYTEST_ARGS", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
