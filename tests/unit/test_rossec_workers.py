"""A stalled env worker is reported within a timeout, naming it (issue 30: a SIGSTOPped worker hung training > 90 s
with no message)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from stsr_train.envs import EnvAdapterError, make_env
from stsr_train.envs import workers as env_workers

TOY = "tests.helpers.toy_env:ToyTeamEnv"


def test_a_stopped_worker_is_reported_naming_it() -> None:
    """Failed on the code of 2026-12-20: step() waited forever on the stopped worker."""
    env = make_env(TOY, 4, {"builds": "team_env", "workers": 2})
    assert isinstance(env, env_workers.WorkerTeamEnv)
    stopped = env._processes[1].pid
    try:
        env.reset([0, 1, 2, 3])
        actions = {t.name: np.ones((4, t.n_agents), np.int64) for t in env.spec.types}
        env.step(actions)
        os.kill(stopped, signal.SIGSTOP)
        started = time.monotonic()
        with pytest.raises(
            EnvAdapterError,
            match=rf"env worker 1 \(worlds 2\.\.3 .*\(pid {stopped}\) has been stopped for \d+ s \(process state T",
        ):
            env.step(actions)
        # Reported after the grace, not after the hang timeout (a bound for the report, not a timing claim).
        assert time.monotonic() - started < env_workers.WORKER_STEP_TIMEOUT_S
    finally:
        os.kill(stopped, signal.SIGCONT)
        env.close()


def test_a_worker_that_never_answers_is_reported_after_the_step_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    env = make_env(TOY, 4, {"builds": "team_env", "workers": 2})
    assert isinstance(env, env_workers.WorkerTeamEnv)
    try:
        env.reset([0, 1, 2, 3])
        monkeypatch.setattr(env_workers, "WORKER_STEP_TIMEOUT_S", 2.0)
        env._connections[0].send(("no_reply_please", None))  # an unknown command: the worker answers with an error
        env._connections[0].recv()  # ... which is consumed here, so the next receive waits on a silent worker
        with pytest.raises(EnvAdapterError, match=r"env worker 0 .*sent no answer within 2 s; it hangs"):
            env._receive(0, None)
    finally:
        env.close()
