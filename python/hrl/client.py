"""A small typed client for hrl-server: one method per RPC, returning the protobuf messages.

    from hrl import Client
    with Client("127.0.0.1:50051") as c:
        op = c.explore(agent_id, budget=2000)
        for snap in c.watch(op):            # one Operation per progress update, until done
            print(snap.progress.fraction, dict(snap.progress.counters))

Failed calls raise :class:`HrlError` (or a subclass by gRPC code, e.g. :class:`NotFound`),
whose text is the code name and the server's message, which says what to fix. A server that
is gone or does not answer raises :class:`Unavailable` or :class:`DeadlineExceeded`, both
``ConnectionError``\s. Unary calls get ``timeout`` seconds; streams (``watch``,
``watch_batch``, ``navigate``) run as long as the work does, and HTTP/2 pings end them with
:class:`Unavailable` within about 30 s of the server freezing or vanishing.

TLS, the token (``$HRL_TOKEN`` when none is given) and ``unix:/path`` addresses: see
:mod:`hrl.connection`.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any, Callable

import grpc

from hrl.connection import default_lease, open_channel
from hrl.v1 import agents_pb2 as ag, agents_pb2_grpc as ag_grpc
from hrl.v1 import behaviours_pb2 as bh, behaviours_pb2_grpc as bh_grpc
from hrl.v1 import environment_pb2 as env, environment_pb2_grpc as env_grpc
from hrl.v1 import experiments_pb2 as ex, experiments_pb2_grpc as ex_grpc
from hrl.v1 import operations_pb2 as ops, operations_pb2_grpc as ops_grpc


class HrlError(Exception):
    """A failed call: ``code`` (a ``grpc.StatusCode``) and the server's ``message``."""

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(f"{code.name}: {message}")
        self.code, self.message = code, message


class NotFound(HrlError): """No such environment, library, operation, batch or agent."""
class InvalidArgument(HrlError): """A bad request; the message names the field."""
class FailedPrecondition(HrlError): """Not now (e.g. the environment is busy, the op unfinished)."""
class ResourceExhausted(HrlError): """Over one of the server's limits."""
class Unauthenticated(HrlError): """No or a wrong bearer token."""
class Unavailable(HrlError, ConnectionError): """No server answers at the address."""
class DeadlineExceeded(HrlError, ConnectionError): """The server did not answer within the timeout."""


_ERRORS: dict[grpc.StatusCode, type[HrlError]] = {
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
}


def error(e: grpc.RpcError) -> HrlError:
    """The HrlError (subclass by code) for a failed gRPC call."""
    code = e.code() if callable(getattr(e, "code", None)) else grpc.StatusCode.UNKNOWN
    details = e.details() if callable(getattr(e, "details", None)) else str(e)
    return _ERRORS.get(code, HrlError)(code, details or "")


def _json(v: Mapping[str, Any] | str | None) -> str:
    return "" if v is None else v if isinstance(v, str) else json.dumps(v)


def _video(video: Mapping[str, Any] | ag.VideoOptions | bool | None) -> ag.VideoOptions | None:
    """``True`` for the defaults (top camera, 480 × 480, 30 fps, a frame every 2 steps, the
    overlay drawn), a dict of VideoOptions' fields, or the message itself."""
    if video is None or video is False:
        return None
    if video is True:
        return ag.VideoOptions()
    if isinstance(video, ag.VideoOptions):
        return video
    return ag.VideoOptions(**video)


def _write_atomically(path: str, data: bytes | bytearray) -> None:
    """Writes ``path`` through a temporary file beside it and a rename: a failed write
    leaves nothing."""
    fd, tmp = tempfile.mkstemp(prefix=".hrl-", dir=os.path.dirname(path) or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _id(x: Any) -> str:
    """An id string, or the ``id`` of a message (Operation, Batch, Agent, Environment)."""
    return x if isinstance(x, str) else x.id


class Client:
    """A connection to hrl-server at ``address`` (``HOST:PORT`` or ``unix:/path``); ``token``,
    when the server requires one, is sent as ``authorization: Bearer <token>`` (default
    ``$HRL_TOKEN``); ``root_certificates`` (PEM bytes or a file) or ``credentials`` make the
    channel TLS."""

    def __init__(self, address: str, token: str | None = None, timeout: float = 30.0,
                 root_certificates: bytes | str | None = None,
                 credentials: grpc.ChannelCredentials | None = None):
        self.address, self.timeout = address, timeout
        self._channel, self._metadata = open_channel(address, token, root_certificates, credentials)
        self.environments = env_grpc.EnvironmentServiceStub(self._channel)
        self.behaviours = bh_grpc.BehaviourServiceStub(self._channel)
        self.operations = ops_grpc.OperationServiceStub(self._channel)
        self.experiments = ex_grpc.ExperimentServiceStub(self._channel)
        self.agents = ag_grpc.AgentServiceStub(self._channel)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Closes the channel (calls in flight are cancelled)."""
        self._channel.close()

    def _call(self, method: Callable[..., Any], request: Any) -> Any:
        try:
            return method(request, timeout=self.timeout, metadata=self._metadata)
        except grpc.RpcError as e:
            raise error(e) from None

    def _pages(self, method: Callable[..., Any], request: Callable[[str], Any],
               field: str) -> list[Any]:
        """Every item of a paged list RPC: ``request(token)`` makes each page's request."""
        out, token = [], ""
        while True:
            page = self._call(method, request(token))
            out.extend(getattr(page, field))
            if not (token := page.next_page_token):
                return out

    def _stream(self, method: Callable[..., Any], request: Any) -> Iterator[Any]:
        call = method(request, metadata=self._metadata)
        try:
            yield from call
        except grpc.RpcError as e:
            raise error(e) from None
        finally:
            call.cancel()  # a no-op when the stream ended; stops it when the caller broke off

    # --- environments -------------------------------------------------------------------

    def create_environment(self, arena: str | env.ArenaSpec = "free", gear: int = 150,
                           seed: int = 0, contact_forces: bool = False,
                           **fields: Any) -> env.Environment:
        """Creates an environment in a built-in arena (by name) or an ``ArenaSpec``; other
        CreateEnvironmentRequest fields (fall_handling, health_rule, reward) by keyword."""
        spec = env.ArenaSpec(builtin=arena) if isinstance(arena, str) else arena
        fields.setdefault("lease", default_lease())
        return self._call(self.environments.CreateEnvironment, env.CreateEnvironmentRequest(
            arena=spec, gear=gear, seed=seed, contact_forces=contact_forces, **fields))

    def reset_environment(self, env_id: str, seed: int | None = None,
                          qpos: Sequence[float] = (),
                          qvel: Sequence[float] = ()) -> env.EnvironmentState:
        """Resets to a seeded random state (reseeding first if ``seed``) or to qpos/qvel."""
        return self._call(self.environments.ResetEnvironment, env.ResetEnvironmentRequest(
            id=env_id, seed=seed, qpos=list(qpos), qvel=list(qvel)))

    def step_environment(self, env_id: str, actions: Iterable[Sequence[float]],
                         include_raw: bool = False,
                         last_only: bool = False) -> env.StepEnvironmentResponse:
        """Applies ``actions`` in order (one physics step each); one transition per action
        (only the last with ``last_only``)."""
        return self._call(self.environments.StepEnvironment, env.StepEnvironmentRequest(
            id=env_id, actions=[env.Action(values=list(a)) for a in actions],
            include_raw=include_raw, last_only=last_only))

    def step_environments(self, actions: Mapping[str, Sequence[float]],
                          include_raw: bool = False) -> list[env.Transition]:
        """Steps several environments by one action each, in parallel; transitions in order."""
        steps = [env.EnvironmentAction(id=i, action=env.Action(values=list(a)))
                 for i, a in actions.items()]
        return list(self._call(self.environments.StepEnvironments, env.StepEnvironmentsRequest(
            steps=steps, include_raw=include_raw)).transitions)

    def get_environment_state(self, env_id: str) -> env.EnvironmentState:
        """The current observation and raw state, without stepping."""
        return self._call(self.environments.GetEnvironmentState,
                          env.GetEnvironmentStateRequest(id=env_id))

    def list_environments(self, lease: str = "") -> list[env.Environment]:
        """All live environments (only ``lease``'s, when given)."""
        request = env.ListEnvironmentsRequest(lease=lease)
        return list(self._call(self.environments.ListEnvironments, request).environments)

    def renew_lease(self, lease: str | None = None) -> env.LeaseResponse:
        """Keeps every environment of ``lease`` (default: this process's) alive for another
        ``limits.environment_idle_secs``."""
        return self._call(self.environments.RenewLease,
                          env.LeaseRequest(lease=lease or default_lease()))

    def release_lease(self, lease: str | None = None) -> env.LeaseResponse:
        """Deletes every environment of ``lease`` (default: this process's), for example those
        an earlier run with the same ``$HRL_LEASE`` left behind."""
        return self._call(self.environments.ReleaseLease,
                          env.LeaseRequest(lease=lease or default_lease()))

    def list_arenas(self) -> list[env.BuiltinArena]:
        """The built-in arenas, with their maze maps or wall lists."""
        return list(self._call(self.environments.ListArenas, env.ListArenasRequest()).arenas)

    def delete_environment(self, env_id: str) -> None:
        """Deletes an environment."""
        self._call(self.environments.DeleteEnvironment, env.DeleteEnvironmentRequest(id=env_id))

    # --- behaviour libraries ------------------------------------------------------------

    def train_library(self, spec: Mapping[str, Any] | str) -> ops.Operation:
        """Starts training a library from a spec (dict or JSON); returns the QUEUED operation."""
        return self._call(self.behaviours.TrainLibrary,
                          bh.TrainLibraryRequest(spec_json=_json(spec)))

    def list_libraries(self, page_size: int = 0) -> list[bh.Library]:
        """Every library the caller may use, oldest first (all pages)."""
        return self._pages(self.behaviours.ListLibraries,
                           lambda t: bh.ListLibrariesRequest(page_size=page_size, page_token=t),
                           "libraries")

    def share_library(self, library_id: str, shared: bool = True) -> bh.Library:
        """Lets every user use a library one trained (``shared=False``: only oneself again)."""
        return self._call(self.behaviours.ShareLibrary,
                          bh.ShareLibraryRequest(id=library_id, shared=shared))

    def get_library(self, library_id: str, include_curves: bool = False) -> bh.Library:
        """One library with its manifest (``manifest_json``)."""
        return self._call(self.behaviours.GetLibrary, bh.GetLibraryRequest(
            id=library_id, include_curves=include_curves))

    def delete_library(self, library_id: str) -> None:
        """Deletes a library's record and files."""
        self._call(self.behaviours.DeleteLibrary, bh.DeleteLibraryRequest(id=library_id))

    def evaluate_library(self, library_id: str, rollouts: int = 0, steps: int = 0,
                         seed: int = 0) -> bh.EvaluateLibraryResponse:
        """Runs each behaviour from rest and measures it (0 rollouts/steps: the defaults)."""
        return self._call(self.behaviours.EvaluateLibrary, bh.EvaluateLibraryRequest(
            id=library_id, rollouts=rollouts, steps=steps, seed=seed))

    # --- operations ---------------------------------------------------------------------

    def get_operation(self, op: str | ops.Operation) -> ops.Operation:
        """One operation ("op-..." or "operations/op-...")."""
        return self._call(self.operations.GetOperation, ops.GetOperationRequest(name=_id(op)))

    def list_operations(self, page_size: int = 0) -> list[ops.Operation]:
        """Every operation, oldest first (all pages)."""
        return self._pages(self.operations.ListOperations, lambda t: ops.ListOperationsRequest(
            page_size=page_size, page_token=t), "operations")

    def cancel_operation(self, op: str | ops.Operation) -> ops.Operation:
        """Asks a queued or running operation to stop; returns it after the request."""
        return self._call(self.operations.CancelOperation, ops.CancelOperationRequest(name=_id(op)))

    def delete_operation(self, op: str | ops.Operation) -> None:
        """Forgets a finished operation (what it produced stays)."""
        self._call(self.operations.DeleteOperation, ops.DeleteOperationRequest(name=_id(op)))

    def download_tensorboard(self, op: str | ops.Operation,
                             out_dir: str | os.PathLike[str]) -> list[str]:
        """Writes the operation's TensorBoard event files into ``out_dir`` (made if missing;
        each through a temporary file and a rename); returns their paths. Then
        ``tensorboard --logdir out_dir``."""
        files: list[tuple[str, bytearray]] = []
        for chunk in self._stream(self.operations.DownloadTensorBoard,
                                  ops.DownloadTensorBoardRequest(name=_id(op))):
            if files and files[-1][0] == chunk.file:
                files[-1][1].extend(chunk.data)
            else:
                files.append((chunk.file, bytearray(chunk.data)))
        written = []
        for name, data in files:
            # "events..." or "RUN/events...": a path from the server must not escape out_dir.
            run, _, file = name.rpartition("/")
            plain = all("/" not in s and "\\" not in s and s not in (".", "..") for s in (run, file))
            if not file.startswith("events.out.tfevents.") or not plain:
                raise HrlError(grpc.StatusCode.DATA_LOSS,
                               f"the server sent an event file named {name!r}")
            run_dir = os.path.join(os.fspath(out_dir), run)
            os.makedirs(run_dir, exist_ok=True)
            path = os.path.join(run_dir, file)
            _write_atomically(path, data)
            written.append(path)
        return written

    def watch(self, op: str | ops.Operation) -> Iterator[ops.Operation]:
        """Yields the operation's snapshots (the current one, then one per progress update),
        the last one with ``done`` set."""
        request = ops.WatchOperationRequest(name=_id(op))
        for snap in self._stream(self.operations.WatchOperation, request):
            yield snap
            if snap.done:
                return

    def wait(self, op: str | ops.Operation) -> ops.Operation:
        """Blocks until the operation is done; returns its final snapshot."""
        last = None
        for last in self.watch(op):
            pass
        return last if last is not None else self.get_operation(op)

    # --- experiment batches -------------------------------------------------------------

    def submit_batch(self, spec: Mapping[str, Any] | str) -> ex.Batch:
        """Validates and queues a batch spec (dict or JSON); returns the QUEUED batch."""
        return self._call(self.experiments.SubmitBatch,
                          ex.SubmitBatchRequest(spec_json=_json(spec)))

    def get_batch(self, batch: str | ex.Batch) -> ex.Batch:
        """One batch with every run's state and progress."""
        return self._call(self.experiments.GetBatch, ex.GetBatchRequest(id=_id(batch)))

    def list_batches(self, page_size: int = 0) -> list[ex.Batch]:
        """Every batch, oldest first (all pages; without their run lists)."""
        return self._pages(self.experiments.ListBatches, lambda t: ex.ListBatchesRequest(
            page_size=page_size, page_token=t), "batches")

    def cancel_batch(self, batch: str | ex.Batch) -> ex.Batch:
        """Cancels a batch (finished runs keep their results)."""
        return self._call(self.experiments.CancelBatch, ex.CancelBatchRequest(id=_id(batch)))

    def retry_batch(self, batch: str | ex.Batch) -> ex.Batch:
        """Queues the batch's failed runs again on its backend (the others keep their results)."""
        return self._call(self.experiments.RetryBatch, ex.RetryBatchRequest(id=_id(batch)))

    def delete_batch(self, batch: str | ex.Batch) -> None:
        """Deletes a finished batch with its runs and results."""
        self._call(self.experiments.DeleteBatch, ex.DeleteBatchRequest(id=_id(batch)))

    def watch_batch(self, batch: str | ex.Batch) -> Iterator[ex.Batch]:
        """Yields the batch's snapshots, one per change, the last one with ``done`` set."""
        for snap in self._stream(self.experiments.WatchBatch, ex.WatchBatchRequest(id=_id(batch))):
            yield snap
            if snap.done:
                return

    def batch_results(self, batch: str | ex.Batch,
                      include_result_json: bool = False) -> ex.BatchResults:
        """The finished runs' results, per-task summaries and the paper table."""
        return self._call(self.experiments.GetBatchResults, ex.GetBatchResultsRequest(
            id=_id(batch), include_result_json=include_result_json))

    # --- agents -------------------------------------------------------------------------

    def train_dynamics(self, library_id: str,
                       config: Mapping[str, Any] | str | None = None) -> ops.Operation:
        """Starts training a library's dynamics models; returns the QUEUED operation."""
        return self._call(self.agents.TrainDynamics, ag.TrainDynamicsRequest(
            library_id=library_id, config_json=_json(config)))

    def create_agent(self, library_id: str, env_id: str,
                     graph_config: Mapping[str, Any] | str | None = None) -> ag.Agent:
        """Creates an agent on a library with dynamics, driving a live environment."""
        return self._call(self.agents.CreateAgent, ag.CreateAgentRequest(
            library_id=library_id, env_id=env_id, graph_config_json=_json(graph_config)))

    def get_agent(self, agent_id: str) -> ag.Agent:
        """One agent."""
        return self._call(self.agents.GetAgent, ag.GetAgentRequest(id=agent_id))

    def list_agents(self, page_size: int = 0) -> list[ag.Agent]:
        """Every agent the caller may use, oldest first (all pages)."""
        return self._pages(self.agents.ListAgents, lambda t: ag.ListAgentsRequest(
            page_size=page_size, page_token=t), "agents")

    def delete_agent(self, agent_id: str) -> None:
        """Deletes an agent's record and graph (not its environment or library)."""
        self._call(self.agents.DeleteAgent, ag.DeleteAgentRequest(id=agent_id))

    def attach(self, agent_id: str, env_id: str) -> ag.Agent:
        """Points an agent at another live environment of the same arena and gear."""
        return self._call(self.agents.AttachEnvironment, ag.AttachEnvironmentRequest(
            agent_id=agent_id, env_id=env_id))

    def explore(self, agent_id: str, budget: int = 0,
                video: Mapping[str, Any] | ag.VideoOptions | bool | None = None) -> ops.Operation:
        """Starts a reward-free exploration of at most ``budget`` steps (0: 20000). With
        ``video`` (``True`` or VideoOptions' fields, e.g. ``{"stride": 10}``) it is filmed;
        the finished operation's result names the video (``video_id``)."""
        return self._call(self.agents.Explore, ag.ExploreRequest(
            agent_id=agent_id, budget=budget, video=_video(video)))

    def get_graph(self, agent_id: str) -> ag.Graph:
        """The agent's graph, with an SVG picture."""
        return self._call(self.agents.GetGraph, ag.GetGraphRequest(agent_id=agent_id))

    def navigate(self, agent_id: str, goal_x: float, goal_y: float, max_steps: int = 0,
                 direct: bool = False,
                 video: Mapping[str, Any] | ag.VideoOptions | bool | None = None,
                 ) -> Iterator[ag.NavigateEvent]:
        """Drives the agent to (goal_x, goal_y): one event per step, then the result event.
        Stopping the iteration early stops the navigation. With ``video`` (as for
        :meth:`explore`) the walk is filmed and the result carries the video's record.

        The call starts here, not at the first ``next()``: a bad argument raises
        ``InvalidArgument`` and an unknown agent ``NotFound`` from this call."""
        for name, v in (("goal_x", goal_x), ("goal_y", goal_y)):
            if not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
                raise InvalidArgument(grpc.StatusCode.INVALID_ARGUMENT,
                                      f"{name}: must be a finite number, got {v!r}")
        call = self.agents.Navigate(ag.NavigateRequest(
            agent_id=agent_id, goal_x=goal_x, goal_y=goal_y, max_steps=max_steps, direct=direct,
            video=_video(video)), metadata=self._metadata)
        try:
            first = next(call)
        except StopIteration:
            return iter(())
        except grpc.RpcError as e:
            raise error(e) from None

        def events() -> Iterator[ag.NavigateEvent]:
            try:
                yield first
                yield from call
            except grpc.RpcError as e:
                raise error(e) from None
            finally:
                call.cancel()  # a no-op when the stream ended; stops it when the caller broke off

        return events()

    def navigate_to(self, agent_id: str, goal_x: float, goal_y: float, max_steps: int = 0,
                    direct: bool = False,
                    video: Mapping[str, Any] | ag.VideoOptions | bool | None = None,
                    ) -> ag.NavigationResult:
        """Drives the agent to (goal_x, goal_y) and returns only the result."""
        for event in self.navigate(agent_id, goal_x, goal_y, max_steps, direct, video):
            if event.WhichOneof("event") == "result":
                return event.result
        raise HrlError(grpc.StatusCode.INTERNAL, "the navigation ended without a result")

    # --- videos -------------------------------------------------------------------------

    def list_videos(self, agent_id: str = "", operation_id: str = "",
                    batch_id: str = "") -> list[ag.Video]:
        """Recorded videos, oldest first; only an agent's, an exploration's or a batch's runs'
        when given."""
        return self._pages(self.agents.ListVideos, lambda t: ag.ListVideosRequest(
            agent_id=agent_id, operation_id=operation_id, batch_id=batch_id, page_token=t),
            "videos")

    def download_video(self, video: str | ag.Video, path: str | os.PathLike[str]) -> ag.Video:
        """Writes a video's MP4 to ``path`` (through a temporary file and a rename, so a
        broken download leaves nothing) after checking its size and sha256 against the
        record; returns the record."""
        record: ag.Video | None = None
        data = bytearray()
        for chunk in self._stream(self.agents.DownloadVideo, ag.DownloadVideoRequest(id=_id(video))):
            if chunk.HasField("video"):
                record = chunk.video
            data.extend(chunk.data)
        if record is None:
            raise HrlError(grpc.StatusCode.INTERNAL, "the download sent no video record")
        sha = hashlib.sha256(data).hexdigest()
        if len(data) != record.size_bytes or sha != record.sha256:
            raise HrlError(grpc.StatusCode.DATA_LOSS,
                           f"video {record.id}: got {len(data)} bytes with sha256 {sha}, the "
                           f"record says {record.size_bytes} bytes with {record.sha256}; "
                           "download it again")
        _write_atomically(os.fspath(path), data)
        return record

    def delete_video(self, video: str | ag.Video) -> None:
        """Deletes a video's file and record."""
        self._call(self.agents.DeleteVideo, ag.DeleteVideoRequest(id=_id(video)))
