"""Process supervision for bringup: the first child to exit is reported, stop_all leaves no process."""
import os
import sys
import time

from dual_arm_scheduler.ros.supervisor import ChildSpec, Supervisor
from harness import wait_for

SLEEPER = (sys.executable, '-c', 'import time; time.sleep(60)')
# a child that ignores SIGINT and has a grandchild: only SIGKILL of the group ends both
STUBBORN = (sys.executable, '-c',
            'import signal, subprocess, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
            'subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]); time.sleep(60)')


def _alive(pid: int) -> bool:
    """Running (a killed grandchild may linger as a zombie until init reaps it: that is not alive)."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def test_first_exit_names_the_child_that_died(tmp_path):
    supervisor = Supervisor(log_dir=tmp_path, stop_grace_s=2.0)
    supervisor.start(ChildSpec('sleeper', SLEEPER))
    supervisor.start(ChildSpec('crasher', (sys.executable, '-c', 'import sys; print("boom"); sys.exit(7)')))
    exited = supervisor.wait_any(timeout_s=20.0)
    assert exited is not None and (exited.name, exited.returncode) == ('crasher', 7)
    assert (tmp_path / 'crasher.log').read_text().strip() == 'boom'
    codes = supervisor.stop_all()
    assert codes['crasher'] == 7 and codes['sleeper'] != 0


def test_stop_all_ends_stubborn_children_and_their_children(tmp_path):
    supervisor = Supervisor(log_dir=tmp_path, stop_grace_s=1.0)
    child = supervisor.start(ChildSpec('stubborn', STUBBORN))
    time.sleep(1.0)
    group = [int(p) for p in os.popen(f'pgrep -g {child.pid}').read().split()]
    assert len(group) == 2, f'expected the child and its grandchild, got {group}'
    supervisor.stop_all()
    time.sleep(0.2)
    assert not any(_alive(pid) for pid in group), 'a process outlived stop_all'
    assert supervisor.wait_any(timeout_s=0.1).name == 'stubborn'


# a supervisor in a process of its own, with SIGINT ignored (a background job of a script),
# printing the pid of its one child and then waiting to be killed
SUPERVISOR_PROCESS = (
    'import signal, sys, time\n'
    'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
    'from dual_arm_scheduler.ros.supervisor import ChildSpec, Supervisor\n'
    f'child = Supervisor().start(ChildSpec("sleeper", {SLEEPER!r}))\n'
    'print(child.pid, flush=True)\n'
    'time.sleep(60)\n')


def _sigint_ignored(pid: int) -> bool:
    with open(f'/proc/{pid}/status') as status:
        mask = next(line for line in status if line.startswith('SigIgn:')).split()[1]
    return bool(int(mask, 16) & (1 << (2 - 1)))


def test_children_die_with_a_killed_supervisor_and_start_with_sigint_at_its_default():
    import subprocess

    supervisor = subprocess.Popen([sys.executable, '-c', SUPERVISOR_PROCESS], stdout=subprocess.PIPE,
                                  text=True, env={**os.environ, 'PYTHONPATH': os.pathsep.join(sys.path)})
    try:
        child_pid = int(supervisor.stdout.readline())
        assert _alive(child_pid)
        assert _sigint_ignored(supervisor.pid) and not _sigint_ignored(child_pid)
        supervisor.kill()                                   # no chance to stop its children
        supervisor.wait(timeout=10)
        assert wait_for(lambda: not _alive(child_pid), 5.0), 'the child outlived its SIGKILLed supervisor'
    finally:
        supervisor.kill()
        supervisor.wait(timeout=10)


def _stamping_child(path, linger_s: float) -> tuple[str, ...]:
    """A child that, on SIGINT, writes when it got it and when it exits (after linger_s)."""
    return (sys.executable, '-c',
            'import signal, sys, time\n'
            'def stop(*_):\n'
            '    got = time.monotonic()\n'
            f'    time.sleep({linger_s})\n'
            f'    open({str(path)!r}, "w").write(f"{{got}} {{time.monotonic()}}")\n'
            '    sys.exit(0)\n'
            'signal.signal(signal.SIGINT, stop)\n'
            f'open({str(path)!r} + ".ready", "w").close()\n'
            'time.sleep(60)\n')


def test_stop_all_stops_the_last_started_first_the_first_started_last_and_the_rest_at_once(tmp_path):
    supervisor = Supervisor(log_dir=tmp_path, stop_grace_s=5.0)
    names = ['recorder', 'simulator', 'executor', 'scheduler']
    for name in names:
        supervisor.start(ChildSpec(name, _stamping_child(tmp_path / name, linger_s=0.3)))
    assert wait_for(lambda: all((tmp_path / f'{name}.ready').exists() for name in names), 30.0), \
        'children did not start'
    assert supervisor.stop_all() == {name: 0 for name in names}
    got, left = {}, {}
    for name in names:
        got[name], left[name] = map(float, (tmp_path / name).read_text().split())
    assert got['scheduler'] < left['scheduler'] <= min(got['simulator'], got['executor'])
    # the middle wave is interrupted at once: each got SIGINT before the other one had left
    assert got['simulator'] < left['executor'] and got['executor'] < left['simulator']
    assert max(left['simulator'], left['executor']) <= got['recorder']
