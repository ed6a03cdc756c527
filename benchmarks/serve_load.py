"""Throughput and latency of the served planner under concurrent clients, on the loopback only.

    python benchmarks/serve_load.py [--model models:/zstl-planner@candidate | --model models/trajectory]
        [--clients 1 4] [--requests 100] [--seconds 60] [--workers 2]

Starts ``mlflow models serve --env-manager local`` on 127.0.0.1 (a free port) for the model:
a model URI (``models:/...``, read from ``--tracking-uri``, default ``sqlite:///mlflow.db``)
or a trajectory checkpoint directory, saved first as a pyfunc model in a temporary
directory (``serving.save_planner``). Each request plans the README's scene for one
instruction (a cycle of four). After 5 untimed requests, for each number of clients,
``--requests`` requests are sent (or as many as ``--seconds`` allows), each client on its
own keep-alive connection. Prints the machine's load average first (the figures are only
comparable at a like load), then per number of clients requests/s, p50 and p95 latency in
ms, the number of errors (any answer but 200 with one plan) and the server's CPU time per
request (all its processes); then stops the server with SIGTERM to its process group and
reports how long it took to go (``UVICORN_TIMEOUT_GRACEFUL_SHUTDOWN`` is 2 s unless set).
``--workers`` is ``mlflow models serve -w``: one per core.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import psutil

from zstl.inference import serving

HOST = "127.0.0.1"
INSTRUCTIONS = ("take the next left", "turn around", "go forward two meters", "turn right 90 degrees")
START_S = 180.0
WARMUP = 5


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return sock.getsockname()[1]


def _body(instruction: str) -> bytes:
    rows = [{serving.SCENE: serving.EXAMPLE_SCENE, serving.INSTRUCTION: instruction}]
    return json.dumps({"dataframe_records": rows}).encode()


def _model_uri(model: str, workdir: Path) -> str:
    """``model`` itself, or the pyfunc model saved from the checkpoint directory ``model``."""
    if not Path(model).is_dir():
        return model
    path = workdir / "planner"
    serving.save_planner(Path(model), path)
    return str(path)


def start_server(uri: str, port: int, workers: int, tracking_uri: str, log: Path) -> subprocess.Popen:
    """``mlflow models serve`` in its own process group, once it answers ``/ping``."""
    mlflow_cli = Path(sys.executable).with_name("mlflow")
    command = [str(mlflow_cli), "models", "serve", "-m", uri, "--env-manager", "local", "-h", HOST, "-p", str(port)]
    command += ["-w", str(workers)]
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri, "MLFLOW_DISABLE_TELEMETRY": "true"}
    env.setdefault("UVICORN_TIMEOUT_GRACEFUL_SHUTDOWN", "2")  # uvicorn reads UVICORN_* options from its environment
    with open(log, "w") as out:
        server = subprocess.Popen(command, env=env, stdout=out, stderr=out, start_new_session=True)
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        if server.poll() is not None:
            sys.exit(f"mlflow models serve exited with {server.returncode}:\n{log.read_text()[-3000:]}")
        try:
            connection = http.client.HTTPConnection(HOST, port, timeout=2)
            connection.request("GET", "/ping")
            if connection.getresponse().status == 200:
                return server
        except OSError:
            time.sleep(0.5)
    stop_server(server)
    sys.exit(f"mlflow models serve did not answer /ping in {START_S:.0f} s:\n{log.read_text()[-3000:]}")


def stop_server(server: subprocess.Popen, timeout_s: float = 30.0) -> float:
    """SIGTERM to the server's process group; the seconds until the whole group is gone (SIGKILL after ``timeout_s``)."""
    start = time.monotonic()
    os.killpg(server.pid, signal.SIGTERM)
    while time.monotonic() - start < timeout_s:
        server.poll()
        try:
            os.killpg(server.pid, 0)
        except ProcessLookupError:
            return time.monotonic() - start
        time.sleep(0.05)
    os.killpg(server.pid, signal.SIGKILL)
    server.wait()
    return float("inf")


def _client(
    port: int, bodies: list[bytes], deadline: float, counter: Iterator[int], latencies: list[float], errors: list[int]
) -> None:
    """Requests from ``counter`` on one keep-alive connection (a new one after a failure), until ``deadline``."""
    connection = http.client.HTTPConnection(HOST, port, timeout=60)
    for i in counter:
        if time.monotonic() > deadline:
            return
        start = time.perf_counter()
        try:
            connection.request("POST", "/invocations", bodies[i % len(bodies)], {"Content-Type": "application/json"})
            response = connection.getresponse()
            answer = response.read()
            ok = response.status == 200 and len(json.loads(answer)["predictions"]) == 1
        except (OSError, http.client.HTTPException, ValueError, KeyError):
            ok = False
            connection.close()
            connection = http.client.HTTPConnection(HOST, port, timeout=60)
        latencies.append(time.perf_counter() - start)
        if not ok:
            errors.append(i)


def server_cpu_s(server: subprocess.Popen) -> float:
    """CPU seconds (user + system) the server and its workers have used so far."""
    processes = [psutil.Process(server.pid), *psutil.Process(server.pid).children(recursive=True)]
    return sum(sum(p.cpu_times()[:2]) for p in processes)


def load(server: subprocess.Popen, port: int, clients: int, requests: int, seconds: float) -> dict[str, float]:
    """``requests`` requests (at most ``seconds`` of them) from ``clients`` concurrent clients."""
    bodies, latencies, errors = [_body(text) for text in INSTRUCTIONS], [], []
    counter = iter(range(requests))  # shared: next() on a range iterator is atomic under the GIL
    deadline = time.monotonic() + seconds
    threads = [
        threading.Thread(target=_client, args=(port, bodies, deadline, counter, latencies, errors)) for _ in range(clients)
    ]
    start, cpu = time.perf_counter(), server_cpu_s(server)
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall, cpu = time.perf_counter() - start, server_cpu_s(server) - cpu
    ms = 1000.0 * np.asarray(latencies)
    return {
        "requests": len(ms), "per_s": len(ms) / wall, "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)), "errors": len(errors),
        "cpu_ms": 1000.0 * cpu / max(len(ms), 1),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="models:/zstl-planner@candidate", help="model URI or checkpoint directory")
    parser.add_argument("--tracking-uri", default="sqlite:///mlflow.db", help="where a models:/ URI is looked up")
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 4], help="numbers of concurrent clients")
    parser.add_argument("--requests", type=int, default=100, help="requests per number of clients")
    parser.add_argument("--seconds", type=float, default=60.0, help="time limit per number of clients")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn workers (mlflow models serve -w)")
    args = parser.parse_args()
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg()), flush=True)
    with tempfile.TemporaryDirectory(prefix="serve_load_") as tmp:
        uri, port = _model_uri(args.model, Path(tmp)), _free_port()
        server = start_server(uri, port, args.workers, args.tracking_uri, Path(tmp) / "serve.log")
        try:
            load(server, port, 1, WARMUP, START_S)
            for clients in args.clients:
                r = load(server, port, clients, args.requests, args.seconds)
                print(
                    f"{clients} client(s), {args.workers} worker(s): {r['requests']} requests, {r['per_s']:.1f} requests/s, "
                    f"p50 {r['p50_ms']:.0f} ms, p95 {r['p95_ms']:.0f} ms, "
                    f"{r['errors']} errors; server CPU {r['cpu_ms']:.0f} ms per request", flush=True,
                )  # fmt: skip
        finally:
            gone = stop_server(server)
        print(f"SIGTERM to the server's process group: gone in {gone:.1f} s")


if __name__ == "__main__":
    main()
