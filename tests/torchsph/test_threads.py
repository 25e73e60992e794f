"""torchsph.threads: the thread default of a run on a shared machine (issue 23, item 6)."""
import os


def test_default_threads_leave_busy_cores_alone(monkeypatch):
    """torchsph run's thread default: the idle cores of the affinity mask, never below 1 or above the mask."""
    from torchsph import threads

    monkeypatch.setattr(threads, "affinity_cores", lambda: 2)
    assert threads.default_threads(load=0.0) == 2
    assert threads.default_threads(load=1.2) == 1
    assert threads.default_threads(load=7.0) == 1
    monkeypatch.setattr(threads, "affinity_cores", lambda: 16)
    assert threads.default_threads(load=3.4) == 13
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (20.0, 0.0, 0.0))
    assert threads.default_threads() == 1


def test_import_sets_a_passive_wait_policy_unless_the_environment_chose():
    import subprocess
    import sys

    code = "import torchsph, os; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == \
        "PASSIVE"
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == \
        "ACTIVE"
