"""Evaluation on a Ray cluster: `mapless eval --ray [ADDRESS]` (docs/ray.md).

The local path cuts an evaluation into fixed work units: blocks of runner.BLOCK episodes for a
scenario; for a suite, one task per world (its generation and optimum) and one per world and
controller. It hands them to worker processes. RayExecutor hands the same units to Ray tasks
behind the concurrent.futures interface that runner.evaluate and suite.run_suite take. A unit is
a pure function of its spec and its episodes' setups (drawn up front from the seed), so the
results are the local path's for the same seed, whatever the cluster.

What travels with a task: the spec (the scenario as parsed here), the setups, and the ONNX
policy as bytes, put into the object store once and written on each node to a file named by
their SHA-256. What has to be on every node is the mapless wheel with its C core, the same build
as here. connect() asks every node for its C core's GUID (a hash of the model's sources, set by
CMakeLists.txt) before any work starts and refuses a node whose GUID differs or that cannot
load the package.

Ray is optional (`pip install 'mapless[ray]'`); nothing here is imported by the local path.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import re
import socket
import tempfile
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from pathlib import Path

from mapless.errors import UserError

log = logging.getLogger(__name__)

INSTALL_HINT = "Ray is not installed here: pip install 'mapless[ray]' (docs/ray.md)"
GCS_CHECK_TIMEOUT_S = 10.0  # a GCS answers its cluster id at once; on a WAN allow a few round trips
NODE_CHECK_TIMEOUT_S = 120.0  # a node's first task starts a worker process and imports mapless
_IMPORT_FAILED = "failed to import on the worker"  # Ray's words when a task's code cannot be unpickled


def import_ray():
    """The ray module, or a UserError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    return ray


@dataclass(frozen=True)
class Cluster:
    """What the run was on (recorded in the result JSON's "run")."""

    address: str  # as given ("local" for a Ray instance started here)
    nodes: int
    cpus: int

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@contextlib.contextmanager
def connect(address: str | None, flag: str = "--ray"):
    """Connect to the Ray cluster at `address` (None: RAY_ADDRESS, else the cluster `ray start`
    left on this machine, else a new local instance), check its nodes, yield a Cluster; shut the
    connection down afterwards if it was opened here. A process already connected (a test's
    cluster) is used as it is."""
    ray = import_ray()
    opened = False
    shown = address or "local"
    if not ray.is_initialized():
        shown = _resolve(address, flag)
        try:
            ray.init(address=shown, logging_level=logging.WARNING, configure_logging=True, include_dashboard=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise UserError(f"{flag} {shown}: cannot connect to a Ray cluster ({_first_line(exc)}); start one "
                            "with `ray start --head` and pass the address it prints") from None
        opened = True
    try:
        nodes = check_nodes()
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            raise UserError(f"{flag} {shown}: the cluster has no CPU to run tasks on ({nodes} node(s))")
        yield Cluster(shown, nodes, cpus)
    finally:
        if opened:
            ray.shutdown()


def _resolve(address: str | None, flag: str) -> str:
    """The address to give ray.init, checked first with one TCP connect: ray.init waits minutes
    on an address where nothing listens. Without one, as ray.init looks (RAY_ADDRESS, then the
    cluster the last `ray start` on this machine recorded), except that a recorded cluster that
    no longer answers gives a new local instance instead of the wait."""
    if address:
        _check_reachable(address, f"{flag} {address}")
        return address
    env = os.environ.get("RAY_ADDRESS")
    if env:
        _check_reachable(env, f"{flag} (RAY_ADDRESS={env})")
        return env
    # Ray's temp folder: $RAY_TMPDIR or the system's, then ray/ (ray._common.utils.get_user_temp_dir)
    recorded_file = Path(os.environ.get("RAY_TMPDIR") or tempfile.gettempdir()) / "ray" / "ray_current_cluster"
    try:
        recorded = recorded_file.read_text().strip()
    except OSError:
        return "local"
    try:
        _check_reachable(recorded, "")
        return recorded
    except UserError:
        log.warning("the Ray cluster recorded in %s (%s) does not answer: starting a local one", recorded_file, recorded)
        return "local"


def _check_reachable(address: str, what: str) -> None:
    if address in ("auto", "local"):
        return  # Ray finds the cluster itself, or starts one, and fails at once when it cannot
    m = re.fullmatch(r"(?:ray://)?\[?([^\]]+?)\]?:(\d+)", address.strip())
    if not m:
        raise UserError(f"{what}: not a Ray address (HOST:PORT as `ray start --head` prints it, ray://HOST:PORT, "
                        "auto or local)")
    host, port = m.group(1), int(m.group(2))
    try:
        socket.create_connection((host, port), timeout=10).close()
    except OSError as exc:
        raise UserError(f"{what}: no Ray cluster answers there ({exc.strerror or exc}); start one with "
                        "`ray start --head` and pass the address it prints") from None
    if not address.strip().startswith("ray://"):
        _check_gcs(f"{host}:{port}", what)


def _check_gcs(address: str, what: str) -> None:
    """Ask the port for its cluster id, the GCS's first answer to a driver, with a deadline: on a
    port where something else listens (the dashboard's 8265, any web server) ray.init retries
    for minutes, or for ever, and prints a warning a second."""
    try:
        import grpc
        from ray.core.generated import gcs_service_pb2, gcs_service_pb2_grpc
    except ImportError:
        return  # a Ray without its generated stubs: ray.init finds out itself
    # no HTTP/2 there, no such gRPC service (a proxy's 404, the Ray Client port without ray://), no answer
    not_a_gcs = {grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.UNIMPLEMENTED, grpc.StatusCode.DEADLINE_EXCEEDED}
    with grpc.insecure_channel(address) as channel:
        try:
            gcs_service_pb2_grpc.NodeInfoGcsServiceStub(channel).GetClusterId(
                gcs_service_pb2.GetClusterIdRequest(), timeout=GCS_CHECK_TIMEOUT_S)
        except grpc.RpcError as exc:
            code = exc.code() if hasattr(exc, "code") else None
            if code not in not_a_gcs:
                return  # a GCS that answered, if only to ask for its token (ray.init brings it)
            detail = (exc.details() or str(code)).splitlines()[0]
            raise UserError(f"{what}: something answers there but not a Ray cluster's GCS ({detail}); pass the "
                            "address `ray start --head` prints (port 6379 by default, not the dashboard's)") from None


# ----------------------------------------------------------------------- the nodes ---
def node_report() -> dict:
    """Runs on a node: the mapless there and its C core (PlantLibraryError if it does not load)."""
    import mapless
    from mapless.plant import native

    return {"version": mapless.__version__, "guid": native.guid()}


def check_nodes(timeout_s: float = NODE_CHECK_TIMEOUT_S) -> int:
    """One task on every live node; UserError naming the first node that cannot import mapless,
    cannot load its C core, or has another build of it than this machine. Returns the node count."""
    ray = import_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = node_report()
    probe = ray.remote(num_cpus=0, max_retries=0)(node_report)
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    refs = {probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote():
            n.get("NodeManagerAddress", n["NodeID"]) for n in nodes}
    ready, late = ray.wait(list(refs), num_returns=len(refs), timeout=timeout_s)
    if late:
        raise UserError(f"Ray node {refs[late[0]]}: no answer to a first task within {timeout_s:.0f} s "
                        "(the node is overloaded or cannot start a worker process)")
    for ref in ready:
        try:
            theirs = ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - every failure becomes the node's one line
            raise task_error(exc, refs[ref]) from None
        if theirs["guid"] != here["guid"] or theirs["version"] != here["version"]:
            raise UserError(f"Ray node {refs[ref]}: mapless {theirs['version']} with C core {theirs['guid']}, "
                            f"here {here['version']} with {here['guid']}: install the same wheel on every node "
                            "(docs/ray.md)")
    return len(nodes)


def task_error(exc: BaseException, node: str | None = None) -> BaseException:
    """A task's failure as the user should see it: one line (a UserError) where the node lacks the
    package or the C core, or where the task itself refused its input; anything else unchanged
    (a bug, with Ray's remote traceback)."""
    ray = import_ray()
    if not isinstance(exc, ray.exceptions.RayTaskError):
        return exc
    from mapless.plant.native import PlantLibraryError

    where = node or getattr(exc, "ip", None) or _ip_of(exc) or "?"
    cause = exc.cause
    missing = _import_failure(ray, cause)
    if missing:
        return UserError(f"Ray node {where}: the task's code does not import there ({missing}): "
                         "install the mapless wheel, with its C core, on every node (docs/ray.md)")
    if isinstance(cause, PlantLibraryError):
        return UserError(f"Ray node {where}: {_first_line(cause)}: install the mapless wheel, with its C core, "
                         "on every node (docs/ray.md)")
    if isinstance(cause, UserError):
        return UserError(f"Ray node {where}: {cause}")
    return exc


def _import_failure(ray, cause: BaseException) -> str | None:
    """The import error behind a task that could not load its function (Ray: "failed to import
    on the worker") or its arguments (a RaySystemError around the unpickler's error) on a node."""
    if isinstance(cause, ray.exceptions.RaySystemError):
        cause = getattr(cause, "client_exc", cause)
    if isinstance(cause, ImportError):
        return f"{type(cause).__name__}: {cause}"
    if isinstance(cause, RuntimeError) and _IMPORT_FAILED in str(cause):
        return _last_line(cause)
    return None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _last_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _ip_of(exc: BaseException) -> str | None:
    m = re.search(r"ip=([0-9A-Fa-f.:]+)", str(exc))
    return m.group(1) if m else None


# ------------------------------------------------------------------------ the tasks ---
@dataclass(frozen=True)
class _ShippedPolicy:
    digest: str  # SHA-256 of the file's bytes
    ref: object  # ray.ObjectRef of the bytes


def _local_policy(shipped: _ShippedPolicy) -> str:
    """Runs on a node: the policy's bytes as a file there (written once per node and content)."""
    ray = import_ray()
    path = Path(tempfile.gettempdir()) / "mapless-ray-policies" / f"{shipped.digest}.onnx"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(ray.get(shipped.ref))
        os.replace(tmp, path)  # atomic: tasks on one node may write it at once
    return str(path)


def call(fn, args: tuple, policies: dict):
    """Runs on a node: fn(*args) with each spec's policy path replaced by the node's copy."""
    from mapless.evaluation.runner import EvalSpec

    local = [dataclasses.replace(a, policy=_local_policy(policies[a.policy]))
             if isinstance(a, EvalSpec) and a.policy in policies else a for a in args]
    return fn(*local)


class RayExecutor(Executor):
    """concurrent.futures.Executor whose tasks run on the connected Ray cluster, one CPU each.

    A task's failure reaches the future as task_error() makes it; Ray retries a task whose node
    died (the work units are pure, so a retry gives the same result)."""

    def __init__(self, cpus_per_task: float = 1.0):
        ray = import_ray()
        self._ray = ray
        self._remote = ray.remote(num_cpus=cpus_per_task)(call)
        self._policies: dict[str, _ShippedPolicy] = {}
        self._refs: list = []

    def _ship(self, args: tuple) -> dict:
        from mapless.evaluation.runner import EvalSpec

        for a in args:
            if isinstance(a, EvalSpec) and a.policy and a.policy not in self._policies:
                data = Path(a.policy).read_bytes()
                self._policies[a.policy] = _ShippedPolicy(hashlib.sha256(data).hexdigest(), self._ray.put(data))
        return {a.policy: self._policies[a.policy] for a in args if isinstance(a, EvalSpec) and a.policy}

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if kwargs:
            raise TypeError("RayExecutor.submit takes positional arguments only")
        ref = self._remote.remote(fn, args, self._ship(args))
        self._refs.append(ref)
        out: Future = Future()

        def settle(done: Future) -> None:
            if out.cancelled():
                return
            exc = done.exception()
            if exc is None:
                out.set_result(done.result())
            else:
                out.set_exception(task_error(exc))

        ref.future().add_done_callback(settle)
        return out

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if cancel_futures:
            for ref in self._refs:
                with contextlib.suppress(Exception):
                    self._ray.cancel(ref)
        self._refs = []
