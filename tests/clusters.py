"""Real engines for the cluster tests: a one-node Slurm cluster (munge, slurmctld,
slurmd from Debian's ``slurm-wlm`` and ``munge``) and a two-node Ray cluster on
loopback (``ray start --head`` plus ``ray start --address``).

Each lives in a temporary folder of its own (configuration, state, spool, logs,
sockets), listens on ports picked free at start, runs its daemons in the
foreground as children of this process and stops exactly those (nothing is
looked up by name, nothing outside the folder is written: no /etc/slurm, no
/tmp/ray). Clients reach them through the environment they return
(``SLURM_CONF``; the Ray head's address), which a test passes to the commands it
starts; nothing global is set.

``python tests/clusters.py`` starts both, prints how to reach them and stops them
on Ctrl-C (to try the executors by hand).
"""

from __future__ import annotations

import contextlib
import getpass
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SLURM_DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "squeue", "sacct")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


ACCOUNTING_DAEMONS = ("slurmdbd", "mariadbd", "mariadb-install-db", "sacctmgr")


def slurm_missing(accounting: bool = False) -> str | None:
    """Why a Slurm cluster (with ``accounting``: and slurmdbd on MariaDB) cannot be
    started here (None: it can)."""
    missing = [name for name in SLURM_DAEMONS if shutil.which(name) is None]
    if missing:
        return f"Slurm/munge not installed ({', '.join(missing)} missing; make test-cluster)"
    missing = [name for name in ACCOUNTING_DAEMONS if accounting and shutil.which(name) is None]
    if missing:
        return f"slurmdbd/MariaDB not installed ({', '.join(missing)} missing; make test-cluster)"
    if os.geteuid() != 0:
        return "a Slurm cluster needs root here (slurmd runs jobs as their user)"
    return None


def _wait_for(check, what: str, timeout: float, logs: list[Path]) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if check():
            return
        time.sleep(0.3)
    tails = "\n".join(
        f"--- {p}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-20:])
        for p in logs
        if p.is_file()
    )
    raise RuntimeError(f"{what} not up after {timeout:.0f} s\n{tails}")


class _Daemons:
    """A context manager over ``start``/``stop``: a start that fails half-way stops what
    it had started."""

    processes: list[subprocess.Popen]

    def __enter__(self):
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class SlurmCluster(_Daemons):
    """One node (``CPUs`` logical CPUs), partition ``debug``; accounting off, or with
    ``accounting`` through slurmdbd on a MariaDB server of its own (about 6 s more).

    Usage: ``with SlurmCluster() as slurm: subprocess.run([...], env=slurm.env())``.
    """

    def __init__(self, cpus: int = 4, root: Path | None = None, accounting: bool = False):
        self.cpus, self.accounting = cpus, accounting
        self._root = root
        self.processes: list[subprocess.Popen] = []

    def env(self, base: dict | None = None) -> dict:
        """An environment whose Slurm commands talk to this cluster."""
        return {**(os.environ if base is None else base), "SLURM_CONF": str(self.conf)}

    def run(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        """A Slurm client command against this cluster."""
        return subprocess.run(
            args, env=self.env(), capture_output=True, text=True, check=check, timeout=60
        )

    def start(self) -> None:
        # short: munge's and slurm's socket paths must stay under 108 characters
        self.root = self._root or Path(tempfile.mkdtemp(prefix="lb-slurm-"))
        self.root.chmod(0o700)  # munged refuses key and socket folders others can write
        for name in ("munge", "state", "spool", "log"):
            (self.root / name).mkdir(exist_ok=True, mode=0o700)
        munge = self.root / "munge"
        self.conf = self.root / "slurm.conf"
        self.munge_socket = munge / "munge.socket"
        subprocess.run(
            ["mungekey", "--create", "--keyfile", str(munge / "munge.key"), "--force"],
            check=True,
            capture_output=True,
        )
        self._spawn(
            ["munged", "--foreground", "--force", f"--socket={self.munge_socket}",
             f"--key-file={munge / 'munge.key'}", f"--pid-file={munge / 'munged.pid'}",
             f"--log-file={self.root / 'log' / 'munged.log'}",
             f"--seed-file={munge / 'munged.seed'}"],
        )  # fmt: skip
        _wait_for(self.munge_socket.exists, "munged", 20, [self.root / "log" / "munged.log"])
        self.conf.write_text(self._config())
        if self.accounting:
            self._start_slurmdbd()
        logs = [self.root / "log" / n for n in ("slurmctld.log", "slurmd.log")]
        self._spawn(["slurmctld", "-D", "-f", str(self.conf)])
        self._spawn(["slurmd", "-D", "-f", str(self.conf), "-N", "lbnode"])
        _wait_for(self._node_idle, "the Slurm node", 60, logs)

    def _config(self) -> str:
        host = socket.gethostname()
        log = self.root / "log"
        user = getpass.getuser()
        return f"""# generated by tests/clusters.py: one node, accounting off
ClusterName=locbench
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={free_port()}
SlurmdPort={free_port()}
SlurmUser={user}
SlurmdUser={user}
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={self.munge_socket}
StateSaveLocation={self.root / "state"}
SlurmdSpoolDir={self.root / "spool"}
SlurmctldPidFile={self.root / "slurmctld.pid"}
SlurmdPidFile={self.root / "slurmd.pid"}
SlurmctldLogFile={log / "slurmctld.log"}
SlurmdLogFile={log / "slurmd.log"}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
{self._accounting_lines()}
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
KillWait=2
MinJobAge=30
SchedulerParameters=sched_interval=2
NodeName=lbnode NodeHostname={host} NodeAddr=127.0.0.1 CPUs={self.cpus} State=UNKNOWN
PartitionName=debug Nodes=lbnode Default=YES MaxTime=INFINITE State=UP
"""

    def _accounting_lines(self) -> str:
        if not self.accounting:
            return "AccountingStorageType=accounting_storage/none"
        self.dbd_port = free_port()
        return (
            "AccountingStorageType=accounting_storage/slurmdbd\n"
            f"AccountingStorageHost=127.0.0.1\nAccountingStoragePort={self.dbd_port}\n"
            # the munge socket of the connection to slurmdbd (AuthInfo is not used for it)
            f"AccountingStoragePass={self.munge_socket}"
        )

    def _start_slurmdbd(self) -> None:
        """MariaDB in root/db (TCP on 127.0.0.1 only), slurmdbd on it, the cluster
        registered; slurmdbd reads slurmdbd.conf next to SLURM_CONF."""
        db, log = self.root / "db", self.root / "log"
        subprocess.run(
            ["mariadb-install-db", "--user=root", f"--datadir={db}", "--skip-test-db",
             "--auth-root-authentication-method=normal"],
            check=True, capture_output=True, timeout=120,
        )  # fmt: skip
        db_port, socket_path = free_port(), self.root / "db.sock"
        self._spawn(
            ["mariadbd", "--user=root", f"--datadir={db}", f"--socket={socket_path}",
             f"--port={db_port}", "--bind-address=127.0.0.1", f"--pid-file={self.root / 'db.pid'}",
             f"--log-error={log / 'mariadb.log'}"],
        )  # fmt: skip
        _wait_for(socket_path.exists, "MariaDB", 60, [log / "mariadb.log"])
        conf = self.root / "slurmdbd.conf"
        conf.write_text(f"""DbdHost={socket.gethostname()}
DbdAddr=127.0.0.1
DbdPort={self.dbd_port}
SlurmUser={getpass.getuser()}
AuthType=auth/munge
AuthInfo=socket={self.munge_socket}
LogFile={log / "slurmdbd.log"}
PidFile={self.root / "slurmdbd.pid"}
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort={db_port}
StorageUser=root
StorageLoc=slurm_acct_db
""")
        conf.chmod(0o600)
        self._spawn(["slurmdbd", "-D"])
        _wait_for(
            lambda: self.run("sacctmgr", "-i", "add", "cluster", "locbench", check=False)
            .returncode == 0, "slurmdbd", 60, [log / "slurmdbd.log"],
        )  # fmt: skip

    def _spawn(self, args: list[str]) -> None:
        log = open(self.root / "log" / f"{Path(args[0]).name}.out", "ab")  # noqa: SIM115
        self.processes.append(
            subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, env=self.env(), start_new_session=True
            )
        )
        log.close()

    def _node_idle(self) -> bool:
        for process in self.processes:
            if process.poll() is not None:
                raise RuntimeError(f"{process.args[0]} exited with {process.returncode}")
        out = self.run("sinfo", "-h", "-N", "-o", "%t", check=False)
        return out.returncode == 0 and out.stdout.strip() in ("idle", "mix", "alloc")

    def stop(self) -> None:
        """Cancel every job, stop the daemons this object started, remove its folder."""
        if self.processes and shutil.which("scancel") and hasattr(self, "conf"):
            # the jobs' slurmstepd processes are not slurmd's children: let them end first
            subprocess.run(["scancel", "--full", "-u", getpass.getuser()], env=self.env(),
                           capture_output=True, timeout=30)  # fmt: skip
            deadline = time.time() + 30
            while time.time() < deadline and self.run("squeue", "-h", check=False).stdout.strip():
                time.sleep(0.5)
        for process in reversed(self.processes):  # slurmd, slurmctld, then munged
            _terminate(process)
        self.processes = []
        if getattr(self, "root", None) is not None and self._root is None:
            shutil.rmtree(self.root, ignore_errors=True)


def _terminate(process: subprocess.Popen, timeout: float = 20) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


class RayCluster(_Daemons):
    """A head node and a worker node on 127.0.0.1, ``cpus`` CPUs each, every port
    picked here (none of Ray's defaults, so that a local instance started beside it
    meets no taken port). Workers run this Python with the caller's PYTHONPATH, so
    they import locbench, and nothing else of the tests."""

    def __init__(self, cpus: int = 2):
        self.cpus = cpus
        self.processes: list[subprocess.Popen] = []

    def start(self) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="lb-ray-"))
        # Ray's token authentication (on by default): this cluster's own token
        self.token = self.root / "auth_token"
        self.token.write_text(secrets.token_hex(32))
        self.token.chmod(0o600)
        self.address = f"127.0.0.1:{free_port()}"
        ray = str(Path(sys.executable).with_name("ray"))
        common = ["--block", "--disable-usage-stats", f"--num-cpus={self.cpus}",
                  "--node-ip-address=127.0.0.1"]  # fmt: skip
        head = [ray, "start", "--head", f"--port={self.address.split(':')[1]}",
                f"--temp-dir={self.root / 'head'}", "--include-dashboard=false",
                *common, *self._ports(20000)]  # fmt: skip
        self._spawn(head, "head")
        _wait_for(lambda: self._started("head"), "the Ray head", 120, [self.root / "head.out"])
        worker = [ray, "start", f"--address={self.address}", *common, *self._ports(21000)]
        self._spawn(worker, "worker")
        _wait_for(lambda: self._started("worker"), "the Ray worker node", 120,
                  [self.root / "worker.out"])  # fmt: skip
        nodes = self._nodes()
        if nodes != 2:
            raise RuntimeError(f"the Ray head sees {nodes} node(s) alive, not 2")

    def _ports(self, first_worker_port: int) -> list[str]:
        return [
            f"--node-manager-port={free_port()}",
            f"--object-manager-port={free_port()}",
            f"--metrics-export-port={free_port()}",
            f"--dashboard-agent-listen-port={free_port()}",
            f"--dashboard-agent-grpc-port={free_port()}",
            f"--runtime-env-agent-port={free_port()}",
            f"--min-worker-port={first_worker_port}",
            f"--max-worker-port={first_worker_port + 999}",
        ]

    def env(self, base: dict | None = None) -> dict:
        """The caller's environment with this cluster's token (no RAY_ADDRESS: a driver
        names the cluster with ``--address``)."""
        env = {**(os.environ if base is None else base)}
        env.pop("RAY_ADDRESS", None)
        env["RAY_AUTH_TOKEN_PATH"] = str(self.token)
        return env

    def _spawn(self, args: list[str], name: str) -> None:
        log = open(self.root / f"{name}.out", "ab")  # noqa: SIM115
        env = self.env()
        env["RAY_TMPDIR"] = str(self.root)  # the worker node's temp folder, as the head's
        self.processes.append(
            subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        )
        log.close()

    def _started(self, name: str) -> bool:
        for process, which in zip(self.processes, ("head", "worker"), strict=False):
            if process.poll() is not None:
                tail = (self.root / f"{which}.out").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"ray start ({which}) exited with {process.returncode}\n{tail}")
        return "Ray runtime started" in (self.root / f"{name}.out").read_text(errors="replace")

    def _nodes(self) -> int:
        """How many nodes the head sees alive."""
        code = (
            "import ray, sys; ray.init(address=sys.argv[1], logging_level='ERROR'); "
            "print(sum(n['Alive'] for n in ray.nodes()))"
        )
        out = subprocess.run(
            [sys.executable, "-c", code, self.address],
            capture_output=True,
            text=True,
            env=self.env(),
            timeout=120,
        )
        return int(out.stdout.split()[-1]) if out.returncode == 0 and out.stdout.split() else 0

    def node_processes(self, name: str) -> list[int]:
        """PIDs of this cluster's processes whose command line contains ``name``
        (e.g. ``raylet``), found under its own temporary folder's sessions."""
        pids = []
        for proc in Path("/proc").iterdir():
            if not proc.name.isdigit():
                continue
            try:
                cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if name in cmdline and str(self.root) in cmdline:
                pids.append(int(proc.name))
        return pids

    def stop(self) -> None:
        """Stop both nodes (``ray start --block`` takes its node's processes with it)."""
        for process in reversed(self.processes):
            _terminate(process, timeout=60)
        self.processes = []
        if getattr(self, "root", None) is not None:
            shutil.rmtree(self.root, ignore_errors=True)


if __name__ == "__main__":
    with SlurmCluster() as slurm, RayCluster() as ray_cluster:
        print(f"export SLURM_CONF={slurm.conf}")
        print(f"locbench compare --executor ray --address {ray_cluster.address}")
        print("Ctrl-C stops both", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            signal.pause()
