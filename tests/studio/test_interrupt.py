"""Ctrl-C on a resumable command: one line, exit code 130, what is complete kept, and the same
command resumes (a real process group interrupted, as a terminal's Ctrl-C does)."""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _interrupted(args: list[str], cwd: pathlib.Path, after: callable, timeout_s: float = 240.0):
    """Start ``hmr-studio args`` in its own process group, send SIGINT to the group once
    ``after()`` holds, and return (returncode, stdout, stderr)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # SIGINT's default action restored in the child: a test runner started in the background of a
    # non-interactive shell passes SIGINT on ignored, and Python would then never see the Ctrl-C
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", *args], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.monotonic()
        while not after() and proc.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.2)
        assert proc.poll() is None, "the command ended before it could be interrupted"
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        return proc.returncode, out, err
    finally:
        if proc.poll() is None:  # whatever went wrong: no run left behind
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_generate_interrupted_says_so_in_one_line_and_resumes(tmp_path):
    out = tmp_path / "ds"
    samples = out / "samples"

    def some_done() -> bool:
        return samples.is_dir() and len([p for p in samples.iterdir() if not p.name.startswith(".")]) >= 3

    args = ["generate", "--num", "200", "--no-rgb", "--workers", "2", "--no-progress", "--out", str(out)]
    rc, _, err = _interrupted(args, tmp_path, some_done)
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 130, err[-2000:]
    assert lines[-1] == ("hmr-studio: error: generate: interrupted; what is complete is kept: rerun the same command "
                         "to resume"), err[-2000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
    kept = sorted(p.name for p in samples.iterdir() if not p.name.startswith("."))
    assert 3 <= len(kept) < 200
    # the same command goes on from there: over the first n samples, the kept ones are not made again
    n = max(int(name) for name in kept) + 1
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    again = subprocess.run([sys.executable, "-m", "studio.cli", "generate", "--num", str(n), "--no-rgb",
                            "--workers", "1", "--no-progress", "--out", str(out)], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"generate: {n - len(kept)} samples to make, {len(kept)} already finished" in again.stdout, again.stdout
