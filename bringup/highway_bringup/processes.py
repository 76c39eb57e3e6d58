"""The node processes of one ``highway-run``: start, restart, CPU time, stop."""

import json
import os
import pathlib
import signal
import subprocess
import time

CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    """User + system CPU time of a running process [s] (None if it is gone)."""
    try:
        fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class Graph:
    """The node processes of one run."""

    def __init__(self, out_dir, env):
        self.out_dir = pathlib.Path(out_dir)
        self.log_dir = self.out_dir / 'logs'
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.procs = {}
        self.commands = {}
        self.cpu = {}
        self.cpu_trace = []          # (unix time, {name: CPU seconds}) while running

    def start(self, name, command):
        """Start one process with its output in ``logs/<name>.log``."""
        log = open(self.log_dir / f'{name}.log', 'ab')       # noqa: SIM115 (lives with proc)
        self.commands[name] = command
        self.procs[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                            env=self.env, start_new_session=True)
        log.close()

    def restart(self, name):
        """Start a process again with the command it was started with."""
        self.start(name, self.commands[name])
        self.write_pids()

    def write_pids(self):
        """Write ``logs/pids.json`` (node -> pid), for tools that watch or signal the nodes."""
        pids = {n: p.pid for n, p in self.procs.items()}
        (self.log_dir / 'pids.json').write_text(json.dumps(pids, indent=2) + '\n')

    def dead(self, exclude=()):
        """Names of processes that have exited, with their codes."""
        return {n: p.returncode for n, p in self.procs.items()
                if n not in exclude and p.poll() is not None}

    def sample_cpu(self):
        """Remember each live process's CPU time."""
        for name, proc in self.procs.items():
            value = cpu_seconds(proc.pid)
            if value is not None:
                self.cpu[name] = value
        self.cpu_trace.append((time.time(), dict(self.cpu)))

    def cpu_percent(self, start, end):
        """CPU use [% of one core] of each process between two unix times."""
        inside = [(t, c) for t, c in self.cpu_trace if start <= t <= end]
        if len(inside) < 2 or inside[-1][0] - inside[0][0] <= 0:
            return {}
        (t0, c0), (t1, c1) = inside[0], inside[-1]
        return {n: 100.0 * (c1[n] - c0.get(n, 0.0)) / (t1 - t0) for n in c1 if n in c0}

    def stop(self, grace_s=5.0):
        """SIGINT every live process, then SIGKILL what is left after ``grace_s``."""
        live = [p for p in self.procs.values() if p.poll() is None]
        for proc in live:
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        for proc in live:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()

    def log_tail(self, name, lines=15):
        """Last lines of a process's log."""
        path = self.log_dir / f'{name}.log'
        text = path.read_text(errors='replace') if path.exists() else ''
        return '\n'.join(text.splitlines()[-lines:])
