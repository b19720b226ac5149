"""Ensemble members stepped in worker processes, one per CPU core (beyond the paper).

A tracker steps one frame with many small torch operations driven from Python: two trackers
in two threads of one process take turns on the interpreter (three members: 2.45 fps in two
threads against 2.63 one after another, eighteenth session), but in two processes they run
side by side. :class:`WorkerPool` starts ``python -m torchtrack.workers`` once per worker,
hands each the configs of its members, and then talks to it over the child's stdin and stdout
(pickled messages), so that nothing of the caller's script is run again in the child (as
``multiprocessing``'s spawn would do with an unguarded script). Each worker owns its members'
models and states for good; what comes back per frame is each member's results row.

Protocol: the parent writes ``(command, args)``, the worker answers ``("ok", result)`` or
``("error", exception, traceback text)``; end of input ends the worker. Commands:
``initialise (frame, ann, focal_px, kwargs)``, ``restore (rows,)``, ``step (frame, index)``:
each answers ``(per-member info, restarts)`` (:func:`_serve`).
"""
from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import traceback
from dataclasses import replace
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])


class WorkerPool:
    """``len(groups)`` worker processes; worker ``w`` holds members with configs
    ``groups[w]``. :meth:`call` sends one command to every worker and returns their answers in
    order; a worker's :class:`~torchtrack.errors.UserError` is raised here as it is, any other
    failure as a ``RuntimeError`` carrying the worker's traceback."""

    def __init__(self, groups):
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   PYTHONPATH=os.pathsep.join([_ROOT] + [p for p in [
                       os.environ.get("PYTHONPATH")] if p]))
        self.procs = []
        try:
            for configs in groups:
                proc = subprocess.Popen([sys.executable, "-m", "torchtrack.workers"],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
                self.procs.append(proc)
                self._send(proc, list(configs))
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _send(proc, message) -> None:
        try:
            pickle.dump(message, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise RuntimeError(f"an ensemble worker process exited unexpectedly (status "
                               f"{proc.poll()})") from e

    @staticmethod
    def _receive(proc):
        try:
            return pickle.load(proc.stdout)
        except EOFError as e:
            raise RuntimeError(f"an ensemble worker process exited unexpectedly (status "
                               f"{proc.wait()})") from e

    def call(self, command: str, *args) -> list:
        for proc in self.procs:             # all first, so that the workers run side by side
            self._send(proc, (command, args))
        answers = [self._receive(proc) for proc in self.procs]
        for answer in answers:
            if answer[0] == "error":
                from .errors import UserError

                _, exc, text = answer
                if isinstance(exc, UserError):
                    raise exc
                raise RuntimeError(f"an ensemble worker failed:\n{text}")
        return [result for _, result in answers]

    def close(self) -> None:
        """End the workers (their input closed; killed if still running a second later)."""
        for proc in self.procs:
            try:
                proc.stdin.close()
            except OSError:
                pass
        for proc in self.procs:
            try:
                proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        self.procs = []

    def __del__(self):
        self.close()


def _serve(stdin, stdout) -> None:
    """The worker's loop (module docstring): build the members, then answer commands."""
    import torch

    from .tracker import scoring_executor, single_tracker

    torch.set_num_threads(1)
    configs = pickle.load(stdin)
    executor = scoring_executor(configs[0])
    trackers = [single_tracker(config, executor) for config in configs]
    models: list = []
    states: list = []

    def report() -> tuple:
        rows = [(t.outputs(m, s), s.frame) for t, m, s in zip(trackers, models, states)]
        return rows, [t.restarts for t in trackers]

    while True:
        try:
            command, args = pickle.load(stdin)
        except Exception:               # noqa: BLE001 -- input ended (or cut off mid-message)
            return
        try:
            if command == "initialise":
                frame, ann, focal_px, kwargs = args
                pairs = [t.initialise(frame, ann, focal_px, **kwargs) for t in trackers]
                models[:] = [m for m, _ in pairs]
                states[:] = [s for _, s in pairs]
                result = report() + ((models[0].bone_lengths.cpu(), models[0].root_scale,
                                      states[0].rot[0].cpu()),)
            elif command == "restore":
                states[:] = [t.restore(m, s, args[0]) for t, m, s in
                             zip(trackers, models, states)]
                result = report()
            elif command == "step":
                frame, index = args
                states[:] = [t.step(m, replace(s, frame=index), frame) for t, m, s in
                             zip(trackers, models, states)]
                result = report()
            else:
                raise ValueError(f"unknown command {command!r}")
            answer = ("ok", result)
        except Exception as e:          # noqa: BLE001 -- reported to the parent, which raises
            text = traceback.format_exc()
            try:
                pickle.dumps(e)
            except Exception:           # noqa: BLE001 -- an exception that cannot travel
                e = RuntimeError(text)
            answer = ("error", e, text)
        try:
            pickle.dump(answer, stdout, protocol=pickle.HIGHEST_PROTOCOL)
            stdout.flush()
        except OSError:                 # the parent is gone (killed): nothing to answer
            return


def main() -> None:
    # Ctrl-C reaches the whole process group: the parent handles it and closes the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr             # a stray print must not corrupt the protocol
    _serve(stdin, stdout)


if __name__ == "__main__":
    main()
