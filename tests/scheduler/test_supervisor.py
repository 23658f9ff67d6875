"""Process supervision for bringup: the first child to exit is reported, stop_all leaves no process."""
import os
import sys
import time

from dual_arm_scheduler.ros.supervisor import ChildSpec, Supervisor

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
