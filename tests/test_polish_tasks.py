"""repair._run_tasks, the scheduler of the polish's slab tasks: every task once, each after its
predecessors, results in task order, whatever the threads; a task's exception reaches the
caller after the other threads stopped."""
import importlib
import threading
import time

import pytest

repair_mod = importlib.import_module("wellcomposed.repair")


def _chain_case(n, seed):
    # task i depends on a few earlier ones (a random DAG); each records when it ran
    import random

    rng = random.Random(seed)
    preds = [sorted(rng.sample(range(i), min(i, rng.randint(0, 3)))) for i in range(n)]
    log = []
    lock = threading.Lock()

    def task(i):
        def run():
            with lock:
                log.append(("start", i))
            time.sleep(rng.random() * 1e-4)
            with lock:
                log.append(("end", i))
            return i * i
        return run

    return [task(i) for i in range(n)], preds, log


@pytest.mark.parametrize("threads", [1, 2, 4])
@pytest.mark.parametrize("latest", [False, True])
def test_run_tasks_respects_predecessors(monkeypatch, threads, latest):
    monkeypatch.setattr(repair_mod, "_TASKS_LATEST_FIRST", latest)
    for seed in range(5):
        tasks, preds, log = _chain_case(40, seed)
        out = repair_mod._run_tasks(lambda i: tasks[i](), preds, threads)
        assert out == [i * i for i in range(40)]
        starts = [i for kind, i in log if kind == "start"]
        assert sorted(starts) == list(range(40))  # each once
        when = {(kind, i): k for k, (kind, i) in enumerate(log)}
        for i, p in enumerate(preds):
            for j in p:
                assert when["end", j] < when["start", i], (seed, i, j)


def test_run_tasks_latest_first_is_another_order(monkeypatch):
    # (so the polish test that uses it checks a different order)
    tasks, preds, log = _chain_case(30, 1)
    monkeypatch.setattr(repair_mod, "_TASKS_LATEST_FIRST", True)
    repair_mod._run_tasks(lambda i: tasks[i](), [[] for _ in preds], 1)
    assert [i for kind, i in log if kind == "start"] == list(range(29, -1, -1))


@pytest.mark.parametrize("threads", [1, 2])
def test_run_tasks_raises_a_tasks_exception(threads):
    ran = []

    def ok(i):
        return lambda: ran.append(i)

    def bad():
        raise ValueError("task 3")

    tasks = [ok(0), ok(1), ok(2), bad] + [ok(i) for i in range(4, 10)]
    preds = [[]] + [[i - 1] for i in range(1, 10)]  # a chain: nothing after 3 runs
    with pytest.raises(ValueError, match="task 3"):
        repair_mod._run_tasks(lambda i: tasks[i](), preds, threads)
    assert ran == [0, 1, 2]
