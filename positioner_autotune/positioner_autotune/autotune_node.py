"""positioner_autotune: Algorithm 1 through the simulator's (or a real positioner's) drive
services.

The node only wires ROS to two cores: :class:`~positioner_autotune.identification.Identifier`, fed
from the ``actuator/state`` subscription and answered through
``actuator/charge|discharge|hold|release``, and :class:`~positioner_autotune.rules.Rules`, which
turns the identified time constants into settings. Around them it keeps the controller safe:
refused while the controller is out of service, manual mode during the experiment, the new settings
pushed in one atomic SetParameters call and the mode of the request back after it (a mode someone
else set meanwhile wins), and on any failure or cancel the controller left as it was. While the
actuator is forced its lease is renewed (:class:`LeaseKeeper`, from a thread of its own, not from
the sample callback), and a drive source that leaves the one requested (a lapsed lease, a release
by someone else, the fail action) fails the experiment. A stop signal (``on_stop``, called by
``run_nodes``) cancels a running experiment and waits for its cleanup.

One experiment runs at a time, and whatever cannot run is refused before it costs anything: an
action goal while one runs, while the node stops or with ``write_protect``
(:mod:`positioner_runtime.write_protect`, which also refuses every parameter write and the
signature test) is rejected at goal time, without a goal handle or a thread; a service request gets
the reason in its response. Each refusal is logged at most once a second (with the number left out)
and counted on ``/diagnostics`` (``refusals``, ``last_refusal``: the reason a rejected goal could
not be told); none replaces the last result shown there.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    ParameterValue,
    SetParametersResult,
)
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from positioner_autotune.errors import AutotuneError, AutotuneNodeError, FailureReason
from positioner_autotune.identification import (
    DriveRequest,
    IdentificationConfig,
    IdentificationError,
    IdentificationResult,
    Identifier,
    method_of,
)
from positioner_autotune.signature_service import SignatureService
from positioner_autotune.rules import BASES, SETTINGS, Rules, RulesError, default_rules, load_rules
from positioner_runtime.names import (
    AUTOTUNE,
    AUTOTUNE_NODE,
    CONTROLLER_NODE,
    STATE_TOPIC,
    drive_service,
    sampler_node,
)
from positioner_runtime.files import FileError, NotOursError, check_output, write_owned
from positioner_runtime.timestamps import stamp_s
from positioner_runtime.cdr import StateSample, state_sample
from positioner_runtime.answers import NotAnswered, call_resending
from positioner_runtime.errors import StreamError
from positioner_runtime.handover import CellHandover, handover_kwargs
from positioner_msgs.action import Autotune as AutotuneAction
from positioner_msgs.msg import ActuatorState
from positioner_runtime import diagnostics
from positioner_runtime.drive_services import DRIVE_SERVICES, RENEW_SERVICE, source_name
from positioner_runtime.node_main import EXECUTORS, receive_clock_on, run_node, spin_until_stopped
from positioner_runtime.rate_limit import RateLimitedLog
from positioner_runtime.write_protect import declare_write_protect
from positioner_msgs.srv import Autotune

# The controller settings the autotune owns, pushed together; the mode is switched separately. The
# time constants scale the controller's diagnostics thresholds.
IDENTIFIED_PARAMETERS = ('x1_mm', 'x2_mm', 't_up_s', 't_down_s')
TUNED_PARAMETERS = SETTINGS + IDENTIFIED_PARAMETERS
# Longest wait for an experiment's first sample while a publisher of actuator/state is on the
# graph: discovery must run both ways before a best-effort sample flows (`_await_first_sample`).
MATCH_TIMEOUT_S = 10.0
# Longest stale_input_s and service_timeout_s: beyond this a wait is a hang (and Event.wait
# overflows).
MAX_WAIT_S = 3600.0
#: The controller's mode during an experiment, and the one it must refuse experiments in.
EXPERIMENT_MODE = 'manual'
OUT_OF_SERVICE_MODE = 'out_of_service'
#: Runs of the identification after one the identifier could not vouch for (readings_retries): a
#: host loaded for a moment gives a whole run a moment later; one loaded for good fails with the
#: reason.
DEFAULT_READINGS_RETRIES = 2
MAX_READINGS_RETRIES = 5
#: The failures of a loaded host, run again: a timed span missed readings, or every step 7's charge
#: came late or among missing readings. Every other failure is the valve's and fails at once.
UNVOUCHED = frozenset((FailureReason.READINGS_LOST, FailureReason.CHARGE_LATE))
#: The thresholds by which the identifier vouches for its timing, as parameters of this node: the
#: IdentificationConfig fields (their defaults are its own), each with its upper limit and what it
#: says. Sample periods are the sampler's median spacing (2.5 ms at 400 Hz).
VOUCH_PARAMETERS: dict[str, tuple[float, str]] = {
    'late_charge_periods': (
        40.0,
        "step 7's charge may take effect this many sample periods after its request",
    ),
    'late_charge_fraction': (0.5, '... or this fraction of T_up, if longer'),
    'charge_gap_periods': (
        40.0,
        'readings missing where the charge took effect leave its instant unknown: at most this '
        'many sample periods (or max_gap_fraction of T_up, if longer)',
    ),
    'late_charge_retries': (
        5,
        'steps 6-7 run again up to this many times when their charge cannot be vouched for; then '
        'the run fails as charge_late',
    ),
    'max_gap_periods': (
        40.0,
        'a span that times T_up or T_down may miss readings for this many sample periods ...',
    ),
    'max_gap_fraction': (0.5, '... or this fraction of the time constant it times, if longer'),
}
#: The parameters that are durations in (0, MAX_WAIT_S].
SECONDS_PARAMETERS = ('stale_input_s', 'service_timeout_s', 'renew_period_s')
#: The drive sources a lease covers: unless renewed, the actuator falls back to CONTROLLER.
LEASED_SOURCES = frozenset(DRIVE_SERVICES[name] for name in ('charge', 'discharge', 'hold'))
#: What save_to writes, as positioner_runtime.files marks it: a file of this kind it may replace.
SETTINGS_KIND = 'controller settings'
#: save_to names a params file; any other name (a shell profile, authorized_keys, a cron entry) is
#: refused, which keeps the files a peer can make the node create to YAML files.
SAVE_SUFFIXES = ('.yaml', '.yml')


@dataclass(frozen=True)
class Outcome:
    """What one autotune run produced; becomes the service response and the action result."""

    success: bool
    message: str
    result: IdentificationResult | None = None
    settings: dict[str, float] | None = None
    duration_s: float = 0.0
    controller_mode: str = ''  # the mode the controller is left in ('' not reached)
    refused: bool = False  # before anything was touched: logged where refused, not a result

    def fill(self, response):
        response.success, response.message, response.duration_s = (
            self.success,
            self.message,
            self.duration_s,
        )
        response.controller_mode = self.controller_mode
        if self.result is not None:
            response.x1_mm, response.x2_mm = self.result.x1_mm, self.result.x2_mm
            response.t_up_s, response.t_down_s = self.result.t_up_s, self.result.t_down_s
        for name, value in (self.settings or {}).items():
            setattr(response, name, value)
        return response


class _Experiment:
    """One run of the identifier, fed by the state callback, watched by the request's thread.

    ``source`` is the drive source last requested and ``request`` counts the requests; ``leased``
    is the request whose forced source the actuator acknowledged (what a renewal renews), and
    ``source_seen`` whether a sample has shown ``source`` since it was requested: once it has, a
    sample under another source means the actuator left it by itself.
    """

    def __init__(self, identifier: Identifier) -> None:
        self.identifier = identifier
        self.finished = threading.Event()
        self.transport_error: str | None = None
        self.last_sample_wall_s = time.monotonic()
        self.last_sample_t_s = 0.0
        self.source: int | None = None
        self.request = 0
        self.leased: int | None = None
        self.source_seen = False

    def fail(self, message: str) -> None:
        """End the experiment with ``message`` (the first failure is kept)."""
        if self.transport_error is None:
            self.transport_error = message
        self.finished.set()


# Deep enough that a busy moment never drops a sample (1 s at 400 Hz); best effort like the
# publisher.
SAMPLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=400,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


class _Sampler(Node):
    """The 400 Hz half of the autotune: actuator/state in, drive requests out, only during an
    experiment.

    It spins on its own events executor thread, so that the identifier sees every sample within a
    fraction of a millisecond; rclpy's multi-threaded executor, which the long requests need, drops
    about a quarter of a 400 Hz stream and delays the rest by up to 15 ms (measured here), which is
    several per cent of the fastest actuators' T_up. It subscribes to the state stream only between
    :meth:`start_stream` and :meth:`stop_stream`, so an idle autotune costs the cell nothing (but
      for
    /clock under ``use_sim_time``, which it receives for the autotune node: `receive_clock_on`),
    and its name starts with ``_``, which makes it a hidden node (``ros2 node list`` shows it with
    ``-a`` only): it is a part of the autotune node, not a node of its own. It takes the states as
    the middleware's bytes and reads them with :mod:`positioner_runtime.cdr`, as the controller
    does: rclpy's message conversion was the larger part of each sample's cost. In a host of
    whole cells it takes them from the handover instead (``cell_handover``,
    :meth:`~positioner_runtime.handover.CellHandover.tap`), the bytes the simulator published,
    called from the controllers' executor right after the cell's controller: no delivery and no
    wake-up of its own thread per sample.
    """

    def __init__(
        self, name: str, namespace: str, context, cell_handover: CellHandover | None = None
    ) -> None:
        super().__init__(sampler_node(name), namespace=namespace, context=context)
        self._handover = cell_handover
        self._tapped = False
        self.experiment: _Experiment | None = None
        self.latest: StateSample | None = None
        # Bytes on actuator/state that are no ActuatorState: a peer decides how many there are.
        self.refused_states = RateLimitedLog(self.get_logger().warning)
        self.latest_wall_s = 0.0
        self.sample_hook: Callable[[StateSample], None] | None = None  # the signature test's feed
        self._subscription = None
        self.drive = {
            name: self.create_client(Trigger, drive_service(name)) for name in DRIVE_SERVICES
        }
        self.renew = self.create_client(Trigger, drive_service(RENEW_SERVICE))
        self._stop = threading.Event()
        self._executor = EXECUTORS['events'](context)
        self._executor.add_node(self)
        self._thread = threading.Thread(
            target=spin_until_stopped,
            args=(self._executor, context, self._stop),
            name=name,
            daemon=True,
        )
        self._thread.start()

    def start_stream(self) -> None:
        """Take actuator/state: tapped in the cell's handover in a host of whole cells, else
        subscribed (a fresh sample is then awaited by the caller)."""
        self.latest = None
        if self.streaming:
            return
        if self._handover is not None and self._handover.tap(
            self.get_namespace(), self._on_state_serialized, SAMPLE_QOS.depth
        ):
            self._tapped = True
        else:
            self._subscription = self.create_subscription(
                ActuatorState, STATE_TOPIC, self._on_state_serialized, SAMPLE_QOS, raw=True
            )

    def stop_stream(self) -> None:
        if self._tapped:
            self._handover.untap(self.get_namespace(), self._on_state_serialized)
            self._tapped = False
        if self._subscription is not None:
            self.destroy_subscription(self._subscription)
            self._subscription = None

    @property
    def streaming(self) -> bool:
        return self._tapped or self._subscription is not None

    def destroy_node(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        super().destroy_node()

    def _on_state_serialized(self, data: bytes) -> None:
        try:
            sample = state_sample(data)
        except StreamError as err:
            self.refused_states(f'actuator/state refused: {err}')
            return
        self._on_state(sample)

    def _on_state(self, msg: StateSample) -> None:
        self.latest, self.latest_wall_s = msg, time.monotonic()
        hook = self.sample_hook
        if hook is not None:
            hook(msg)
        experiment = self.experiment
        if experiment is None or experiment.finished.is_set():
            return
        if math.isfinite(msg.travel_mm):  # a sensor sending nothing but NaN is lost too
            experiment.last_sample_wall_s = self.latest_wall_s
        t_s = stamp_s(msg.header.stamp)
        experiment.last_sample_t_s = t_s
        if msg.drive_source == experiment.source:
            experiment.source_seen = True
        elif experiment.source_seen:
            identifier = experiment.identifier
            experiment.fail(
                f'the actuator left drive source {source_name(experiment.source)} for '
                f'{source_name(msg.drive_source)} during step {identifier.step} '
                f'({identifier.step_name}): its lease lapsed, someone released it, or '
                'its fail action tripped'
            )
            return
        request = experiment.identifier.update(
            t_s, msg.travel_mm, msg.chamber_pressure_kpa, msg.drive_source == ActuatorState.CHARGE
        )
        if request is not None:
            self.request_drive(experiment, request)
        if experiment.identifier.done:
            experiment.finished.set()

    def request_drive(self, experiment: _Experiment, request: DriveRequest) -> None:
        """Ask the actuator for ``request`` without waiting for the answer."""
        name = request.value  # the service's name (positioner_runtime.drive_services)
        client = self.drive[name]
        if not client.service_is_ready():
            experiment.fail(f'actuator/{name} service not available')
            return
        experiment.request += 1
        number = experiment.request
        experiment.source, experiment.source_seen = DRIVE_SERVICES[name], False

        def done(future) -> None:
            response = future.result()
            if response is None or not response.success:
                message = getattr(response, 'message', 'no response')
                experiment.fail(f'actuator/{name} failed: {message}')
            elif DRIVE_SERVICES[name] in LEASED_SOURCES:
                experiment.leased = number

        client.call_async(Trigger.Request()).add_done_callback(done)

    def renew_lease(self, experiment: _Experiment) -> None:
        """Renew the lease of the forced source the actuator acknowledged last, without waiting.

        A refusal while that request is still the last one fails the experiment (nothing is forced
        any more); one that crossed a newer request is its own lease's business. An actuator that
        serves no renew service leases nothing: there is nothing to renew.
        """
        number = experiment.leased
        if number is None or number != experiment.request or not self.renew.service_is_ready():
            return

        def done(future) -> None:
            response = future.result()
            current = experiment.leased == number == experiment.request
            if response is not None and not response.success and current:
                experiment.fail(f'actuator/{RENEW_SERVICE} refused: {response.message}')

        self.renew.call_async(Trigger.Request()).add_done_callback(done)


class LeaseKeeper:
    """Renews the actuator's forcing lease every ``period_s`` from a thread of its own while an
    experiment forces it, so that a renewal never waits on the sample callback or a request thread.

    The one place of the renewal: the experiment starts it after its first drive request and stops
    it before its release; what a renewal does is :meth:`_Sampler.renew_lease`.
    """

    def __init__(self, renew: Callable[[], None], period_s: float) -> None:
        self._renew, self._period_s = renew, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='lease', daemon=True)

    def __enter__(self) -> LeaseKeeper:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            self._renew()


class AutotuneNode(Node):
    """Service and action ``autotune``; see the module docstring."""

    def __init__(self, *, cell_handover: CellHandover | None = None, **node_kwargs) -> None:
        """``cell_handover``: in a host of whole cells, where the sampler takes the cell's
        states while it strokes (:mod:`positioner_runtime.handover`)."""
        super().__init__(AUTOTUNE_NODE, **node_kwargs)
        self.declare_parameter(
            'controller_node',
            CONTROLLER_NODE,
            ParameterDescriptor(
                description='name of the positioner_controller node, relative to this namespace '
                'or absolute; '
                'fixed at start-up',
                read_only=True,
            ),
        )
        self.declare_parameter(
            'basis',
            'both',
            ParameterDescriptor(
                description="default basis of the rules: 'up' (T_up), 'down' (T_down) or 'both'",
                additional_constraints=' | '.join(BASES),
            ),
        )
        self.declare_parameter(
            'rules_file',
            '',
            ParameterDescriptor(
                description="rules YAML for this positioner model; '' = the packaged default rules"
            ),
        )
        self.declare_parameter(
            'save_to',
            '',
            ParameterDescriptor(
                description="after an applied autotune, write the controller's new settings as a "
                "params YAML here (.yaml or .yml): a new file, or one the autotune wrote itself "
                "and nobody has edited since"
            ),
        )
        self.declare_parameter(
            'stale_input_s',
            1.0,
            _seconds_descriptor(
                'fail when no actuator/state arrives for this long during the experiment'
            ),
        )
        self.declare_parameter(
            'service_timeout_s',
            2.0,
            _seconds_descriptor('timeout of each call to the actuator and controller services'),
        )
        self.declare_parameter(
            'renew_period_s',
            0.3,
            _seconds_descriptor(
                f'period of the actuator/{RENEW_SERVICE} calls while an experiment forces the '
                "actuator; under a third of the actuator's forcing_lease_s"
            ),
        )
        self.declare_parameter(
            'readings_retries',
            DEFAULT_READINGS_RETRIES,
            ParameterDescriptor(
                description='run the identification again, up to this many times, when it could '
                'not vouch for its timing (readings_lost: a span that timed T_up or T_down missed '
                "readings; charge_late: every step 7's charge came late: an overloaded host, a "
                'lossy link); every other failure fails at once',
                integer_range=[IntegerRange(from_value=0, to_value=MAX_READINGS_RETRIES, step=1)],
            ),
        )
        defaults = IdentificationConfig()
        for name, (high, text) in VOUCH_PARAMETERS.items():
            default = getattr(defaults, name)
            self.declare_parameter(name, default, _vouch_descriptor(text, default, high))
        self._rules = self._load_rules(self.get_parameter('rules_file').value)
        self._pending_rules: Rules | None = None
        checked = self._validate_parameters(
            [self.get_parameter(name) for name in ('basis', 'save_to', *SECONDS_PARAMETERS)]
        )
        if not checked.successful:  # the start-up values pass the same checks as later changes
            raise ValueError(checked.reason)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # Every refusal of a request, goal or write: a peer decides how many there are.
        self._refusals = RateLimitedLog(self.get_logger().warning)
        self._readings_repeats = 0  # identification runs repeated after lost readings
        self._protection = declare_write_protect(self, self._refusals)  # last: its check first

        self._busy = threading.Lock()
        self._stopping = threading.Event()  # set by on_stop: whatever runs is cancelled
        # For MATCH_TIMEOUT_S from its start the node's discovery may not have found the cell's
        # other nodes yet (_discovery_wait_s), the simulator until it was first seen.
        self._started_s = time.monotonic()
        self._state_publisher_seen = False
        self._sampler = _Sampler(
            self.get_name(), self.get_namespace(), self.context, cell_handover
        )
        self._clock_source = receive_clock_on(
            self, self._sampler
        )  # /clock off the multi-threaded executor
        declare_write_protect(self._sampler, self._refusals, like=self._protection)
        requests = ReentrantCallbackGroup()
        self._client_group = ReentrantCallbackGroup()
        controller = self.get_parameter('controller_node').value
        self._get_params = self.create_client(
            GetParameters, f'{controller}/get_parameters', callback_group=self._client_group
        )
        self._set_params = self.create_client(
            SetParametersAtomically,
            f'{controller}/set_parameters_atomically',
            callback_group=self._client_group,
        )
        self.create_service(Autotune, AUTOTUNE, self._on_service, callback_group=requests)
        self._action = ActionServer(
            self,
            AutotuneAction,
            AUTOTUNE,
            execute_callback=self._on_goal,
            goal_callback=self._on_goal_request,
            cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            callback_group=requests,
        )
        self._last_outcome: Outcome | None = None
        self._last_cancelled = False
        self._signature = SignatureService(self)
        self._diagnostics_pub = diagnostics.create_publisher(self)
        self.create_timer(diagnostics.PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(f'ready; rules {self._rules.model!r}, controller {controller!r}')

    def destroy_node(self) -> None:
        self._sampler.destroy_node()
        super().destroy_node()

    def on_stop(self, timeout_s: float) -> None:
        """On SIGINT/SIGTERM (``run_nodes``, while the executors spin): cancel a running autotune
        or signature test and wait up to ``timeout_s`` for it to release the actuator and restore
        the controller; later requests are refused."""
        self._stopping.set()
        self._signature.cancel()
        if self._busy.acquire(timeout=timeout_s):
            self._busy.release()
        else:
            self.get_logger().error(
                'stopping: the running experiment did not finish its '
                f'cleanup within {timeout_s:.1f} s'
            )

    # --- parameters -------------------------------------------------------------------------
    def _load_rules(self, path: str) -> Rules:
        return load_rules(Path(path)) if path else default_rules()

    def _validate_parameters(self, parameters) -> SetParametersResult:
        self._pending_rules = (
            None  # rules of an earlier, refused call must not come in with this one
        )
        rules_file = next(  # the one this call sets, else the current one
            (p.value for p in parameters if p.name == 'rules_file'),
            self.get_parameter('rules_file').value,
        )
        for parameter in parameters:
            try:
                if parameter.name == 'rules_file':
                    self._pending_rules = self._load_rules(
                        parameter.value
                    )  # applied once all are accepted
                elif parameter.name == 'basis' and parameter.value not in BASES:
                    raise ValueError(
                        f"basis must be one of {', '.join(BASES)}, got {parameter.value!r}"
                    )
                elif parameter.name in SECONDS_PARAMETERS and not (
                    isinstance(parameter.value, float) and 0 < parameter.value <= MAX_WAIT_S
                ):
                    raise ValueError(
                        f'{parameter.name} must be a number of seconds in (0, {MAX_WAIT_S:g}], '
                        f'got {parameter.value!r}'
                    )
                elif parameter.name == 'save_to' and parameter.value:
                    _check_save_to(parameter.value, rules_file)
            except (RulesError, OSError, ValueError) as err:
                self._pending_rules = None
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _parameters) -> None:
        if self._pending_rules is not None:
            self._rules, self._pending_rules = self._pending_rules, None
            self.get_logger().info(
                f'rules now {self._rules.model!r} from {self.get_parameter("rules_file").value!r}'
            )

    # --- requests ---------------------------------------------------------------------------
    def _on_service(
        self, request: Autotune.Request, response: Autotune.Response
    ) -> Autotune.Response:
        return self._report(
            self._autotune(request.apply, request.basis, method=request.method), cancelled=False
        ).fill(response)

    def _on_goal_request(self, _goal) -> GoalResponse:
        """Reject at goal time what a run would refuse at once (write protected, stopping, an
        experiment running): no goal handle, no thread, no work, and the reason logged at most once
        a second. Two goals racing for a free cell are settled by the run's own lock."""
        if self._why_refused('autotune', take_lock=False):
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_goal(self, goal_handle) -> AutotuneAction.Result:
        def feedback(step: int, step_name: str, travel_pct: float, elapsed_s: float) -> None:
            goal_handle.publish_feedback(
                AutotuneAction.Feedback(
                    step=step, step_name=step_name, travel_pct=travel_pct, elapsed_s=elapsed_s
                )
            )

        outcome = self._report(
            self._autotune(
                goal_handle.request.apply,
                goal_handle.request.basis,
                feedback,
                lambda: goal_handle.is_cancel_requested,
                method=goal_handle.request.method,
            ),
            cancelled=goal_handle.is_cancel_requested,
        )
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif outcome.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return outcome.fill(AutotuneAction.Result())

    def _report(self, outcome: Outcome, *, cancelled: bool) -> Outcome:
        """Log how a request ended unless it succeeded (its success is logged with the settings);
        keep it for the diagnostics. A refusal was logged where it was made."""
        if outcome.refused:
            return outcome
        if cancelled:
            self.get_logger().info(f'autotune cancelled: {outcome.message}')
        elif not outcome.success:
            self.get_logger().warning(outcome.message)
        self._last_outcome, self._last_cancelled = outcome, cancelled
        return outcome

    def _publish_diagnostics(self) -> None:
        experiment, last = self._sampler.experiment, self._last_outcome
        values = {
            'rules': self._rules.model,
            'controller': self.get_parameter('controller_node').value,
            'running': experiment is not None,
            'write_protect': str(self._protection.on).lower(),
            'refusals': self._refusals.count,
            'readings_repeats': self._readings_repeats,
            'last_refusal': self._refusals.last or 'none',
            'last_result': 'none'
            if last is None
            else ('cancelled: ' if self._last_cancelled else '') + last.message,
        }
        # Idle, the node takes no samples (it subscribes only during an experiment): the graph says
        # whether anything publishes actuator/state; during one, the age of the last sample.
        if self._sampler.streaming:
            state_age_s = (
                time.monotonic() - self._sampler.latest_wall_s
                if self._sampler.latest is not None
                else math.inf
            )
            values['actuator_state_age_s'] = f'{state_age_s:.3f}'
            no_state = state_age_s > self.get_parameter('stale_input_s').value
        else:
            publishers = self._state_publishers(self._sampler.resolve_topic_name(STATE_TOPIC))
            values['actuator_state_publishers'] = str(publishers)
            no_state = publishers == 0
        if experiment is not None:
            values['step'] = f'{experiment.identifier.step} ({experiment.identifier.step_name})'
        if no_state:
            level, message = diagnostics.WARN, 'no actuator/state: an autotune would fail'
        elif experiment is not None:
            level, message = diagnostics.OK, f"autotune running: step {values['step']}"
        elif last is not None and not last.success and not self._last_cancelled:
            level, message = diagnostics.WARN, 'last autotune failed'
        else:
            level, message = diagnostics.OK, 'ready'
        diagnostics.publish(self, self._diagnostics_pub, 'autotune', level, message, values)

    def _autotune(
        self,
        apply: bool,
        basis: str,
        feedback: Callable[..., None] | None = None,
        cancelled: Callable[[], bool] = lambda: False,
        *,
        method: str = '',
    ) -> Outcome:
        """The whole procedure; whatever happens, the actuator is released and the controller
        restored."""
        basis = basis or self.get_parameter('basis').value
        if basis not in BASES:
            return self._refused(
                f"basis must be one of {', '.join(BASES)} or empty, got {basis!r}"
            )
        try:
            method = method_of(method)
        except AutotuneError as err:
            return self._refused(str(err))
        refusal = self._refusal('autotune')
        if refusal:
            return Outcome(False, refusal, refused=True)
        self.get_logger().info(
            f'autotune started (apply {apply}, basis {basis!r}, method {method!r})'
        )
        started = time.monotonic()
        try:
            try:
                previous = self._controller_parameters(TUNED_PARAMETERS + ('mode',))
            except AutotuneNodeError as err:
                return Outcome(False, f'controller not reachable, nothing changed: {err}')
            refusal = self._mode_refusal(previous['mode'])
            if refusal:
                return Outcome(False, refusal, controller_mode=str(previous['mode']))
            try:
                self._enter_experiment_mode()
                result, repeats = self._identify_vouched(
                    feedback, lambda: self._stopping.is_set() or cancelled(), method
                )
                settings = asdict(self._rules.settings(result.t_up_s, result.t_down_s, basis))
                if apply:
                    self._set_controller({**settings, **_identified(result)})
                mode = self._mode_after(previous['mode'])
                self._set_controller({'mode': mode})
                unsaved = self._save(settings, result) if apply else ''
            except (IdentificationError, AutotuneNodeError) as err:
                mode = self._restore(previous)
                stopping = ' (the autotune node is stopping)' if self._stopping.is_set() else ''
                return Outcome(
                    False,
                    f'autotune failed: {err}{stopping}; controller restored',
                    duration_s=time.monotonic() - started,
                    controller_mode=mode,
                )
            verb = 'not applied (apply: false)'
            if apply:
                verb = f'applied (not saved: {unsaved})' if unsaved else 'applied'
            message = (
                f'identified ({result.method}) T_up {result.t_up_s:.3f} s, T_down '
                f'{result.t_down_s:.3f} s; settings '
                + ', '.join(f'{k} {v:.4g}' for k, v in settings.items())
                + f' {verb}; controller {mode}'
                + (
                    f'; step 7 run {result.t_up_tries} times, the earlier charges not vouched for'
                    if result.t_up_tries > 1
                    else ''
                )
                + (
                    f'; identified by run {repeats + 1}, the earlier not vouched for'
                    if repeats
                    else ''
                )
            )
            self.get_logger().info(message)
            return Outcome(True, message, result, settings, time.monotonic() - started, mode)
        finally:
            self._busy.release()

    def _refused(self, reason: str) -> Outcome:
        """A request refused before it touched anything, logged at most once a second."""
        self._refusals(reason)
        return Outcome(False, reason, refused=True)

    def _refusal(self, what: str) -> str:
        """Take the cell's experiment lock: '' when taken (the caller releases it), else why
        ``what`` is refused (logged at most once a second)."""
        return self._why_refused(what, take_lock=True)

    def _why_refused(self, what: str, *, take_lock: bool) -> str:
        """Why ``what`` is refused now, logged ('' when it may run: with ``take_lock`` the lock is
        then taken); the same cheap checks at goal time and when a request starts."""
        reason = self._protection.refusal(what)  # logged by the protection
        if reason:
            return reason
        if self._stopping.is_set():
            reason = 'refused: the autotune node is stopping'
        else:
            free = self._busy.acquire(blocking=False) if take_lock else not self._busy.locked()
            if not free:
                reason = 'refused: an autotune or a signature test is already running in this cell'
        if reason:
            self._refusals(reason)
        return reason

    @staticmethod
    def _mode_refusal(mode: object) -> str:
        """Why an experiment may not run with the controller in ``mode`` ('' when it may): a valve
        taken out of service stays where it is held."""
        if mode == OUT_OF_SERVICE_MODE:
            return (
                f'refused: the controller is {OUT_OF_SERVICE_MODE} (set its mode to manual or '
                'auto first); nothing changed, the valve did not move'
            )
        return ''

    def _enter_experiment_mode(self) -> None:
        """The controller to EXPERIMENT_MODE: it holds the stem and lets the experiment move it."""
        self._set_controller({'mode': EXPERIMENT_MODE})

    def _mode_after(self, requested_mode: object) -> object:
        """The mode to leave the controller in after an experiment: the one of the request, unless
        someone changed it from EXPERIMENT_MODE during the run (out of service): theirs wins."""
        current = self._controller_parameters(('mode',))['mode']
        return requested_mode if current == EXPERIMENT_MODE else current

    def _identify_vouched(
        self, feedback, cancelled, method: str
    ) -> tuple[IdentificationResult, int]:
        """The first identification the identifier vouched for, and how many runs before it did;
        up to readings_retries runs again, then the last failure of UNVOUCHED fails.

        A run with a gap in a timed span, or whose every step 7 charged late, is never a result
        (``Identifier._check_readings`` and ``full.charge_doubt`` say why), and a host overloaded
        for a moment usually gives a whole run a moment later. Each run starts afresh from the stem
        where the last one released it."""
        retries, repeats = self.get_parameter('readings_retries').value, 0
        while True:
            try:
                return self._identify(feedback, cancelled, method), repeats
            except IdentificationError as err:
                if err.reason not in UNVOUCHED or repeats == retries or cancelled():
                    raise
                repeats += 1
                self._readings_repeats += 1
                self.get_logger().warning(
                    f'identification run {repeats} of at most {retries + 1} not vouched for '
                    f'({err.reason.value}), running it again: {err.message}'
                )

    def _identify(self, feedback, cancelled, method: str) -> IdentificationResult:
        """Run Algorithm 1 on the live samples; once driven, the actuator is released whatever
        happens."""
        sampler = self._sampler
        stale_s = self.get_parameter('stale_input_s').value
        experiment = _Experiment(Identifier(self._identification_config(), method))
        driven = False  # nothing to release before the first drive request
        sampler.start_stream()
        try:
            self._await_first_sample(stale_s)
            self._await_drive_services()
            experiment.last_sample_t_s = stamp_s(sampler.latest.header.stamp)
            first_request = experiment.identifier.start(experiment.last_sample_t_s)
            sampler.experiment = experiment  # from here on the sample callback feeds it
            driven = True
            sampler.request_drive(experiment, first_request)
            renew_period_s = self.get_parameter('renew_period_s').value
            with LeaseKeeper(lambda: sampler.renew_lease(experiment), renew_period_s):
                self._watch(experiment, feedback, cancelled, stale_s)
            if experiment.transport_error:
                raise AutotuneNodeError(experiment.transport_error)
            if experiment.identifier.error is not None:
                raise experiment.identifier.error
            return experiment.identifier.result
        finally:
            sampler.experiment = None
            experiment.finished.set()
            sampler.stop_stream()
            if driven:
                self._release()

    def _identification_config(self) -> IdentificationConfig:
        """The identifier's settings: its defaults, with the vouching thresholds of this node's
        parameters."""
        return replace(
            IdentificationConfig(),
            **{name: self.get_parameter(name).value for name in VOUCH_PARAMETERS},
        )

    @staticmethod
    def _watch(experiment: _Experiment, feedback, cancelled, stale_s: float) -> None:
        """Until the experiment finishes: feedback at each step and every 0.5 s; a cancel; a lost
        sensor."""
        last_step, last_feedback = None, 0.0
        while not experiment.finished.wait(0.05):
            identifier = experiment.identifier
            now = time.monotonic()
            if feedback and (identifier.step != last_step or now - last_feedback >= 0.5):
                travel = identifier.travel_fraction
                travel_pct = 100.0 * travel if travel is not None else math.nan
                feedback(identifier.step, identifier.step_name, travel_pct, identifier.elapsed_s)
                last_step, last_feedback = identifier.step, now
            if cancelled():
                identifier.cancel(experiment.last_sample_t_s)
                return
            if now - experiment.last_sample_wall_s > stale_s:
                raise AutotuneNodeError(
                    f'no actuator/state with a finite travel for {stale_s:g} s during step '
                    f'{identifier.step} ({identifier.step_name}): actuator or its sensor lost'
                )

    def _await_drive_services(self) -> None:
        """Each drive service of the actuator found, within service_timeout_s, before the first
        request.

        The sample callback that makes the requests cannot wait for one, and a service is often
        discovered a moment after its node's topics (seen on a loaded machine: the state flowed
        while the discharge service was not known yet, and the autotune failed at its first
        request).
        """
        timeout_s = self.get_parameter('service_timeout_s').value
        for client in self._sampler.drive.values():
            self._await_service(
                client, timeout_s, ': is the actuator (simulator) serving its drive services?'
            )

    def _state_publishers(self, topic: str) -> int:
        """How many publishers of ``topic`` (actuator/state) this node's graph knows; remembers
        that one was seen."""
        publishers = self.count_publishers(topic)
        self._state_publisher_seen = self._state_publisher_seen or publishers > 0
        return publishers

    def _await_first_sample(self, stale_s: float) -> None:
        """Wait for a fresh actuator/state on the stream just subscribed to.

        With no publisher on the graph the wait is ``stale_s``, or, while this node has never seen
        one, until MATCH_TIMEOUT_S after its start: a cell whose autotune is asked for as soon as
        it is up (a loaded machine, seen in the suite) has a controller that already sees the
        simulator and an autotune node whose discovery has not found it yet. A publisher on the
        graph gets MATCH_TIMEOUT_S from the subscription on to deliver a first sample: discovery
        must run both ways (this subscription can match the publisher before the publisher knows
        this reader, and a best-effort writer sends only to the readers it knows), which on a
        loaded machine takes longer than ``stale_input_s``. Once samples flow, ``stale_s`` is the
        limit again (the loop of `_identify`).
        """
        sampler, started = self._sampler, time.monotonic()
        topic = sampler.resolve_topic_name(STATE_TOPIC)
        alone_limit_s = stale_s if self._state_publisher_seen else self._discovery_wait_s(stale_s)
        alone_since = None  # since when no publisher has been on the graph
        while sampler.latest is None or time.monotonic() - sampler.latest_wall_s > stale_s:
            now = time.monotonic()
            if self._stopping.is_set():
                raise AutotuneNodeError('the autotune node is stopping')
            if self._state_publishers(topic):
                alone_since = None
                if now - started >= max(MATCH_TIMEOUT_S, stale_s):
                    raise AutotuneNodeError(
                        f'no actuator/state received within {max(MATCH_TIMEOUT_S, stale_s):g} s '
                        'although its publisher is on the graph: is the actuator (simulator) '
                        'stalled?'
                    )
            else:
                alone_since = now if alone_since is None else alone_since
                if now - alone_since >= alone_limit_s:
                    raise AutotuneNodeError(
                        f'no actuator/state received within {alone_limit_s:.3g} s: '
                        'is the actuator (simulator) running?'
                    )
            time.sleep(0.01)

    def _release(self) -> None:
        try:
            self._call(self._sampler.drive['release'], Trigger.Request())
        except AutotuneNodeError as err:
            self.get_logger().error(f'could not release the actuator: {err}')

    def _restore(self, previous: dict[str, object]) -> str:
        """Put the controller's ``previous`` parameters back (its mode as :meth:`_mode_after`
        says); the mode it is left in ('' when the controller could not be reached)."""
        try:
            mode = self._mode_after(previous['mode'])
            self._set_controller({**previous, 'mode': mode})
        except AutotuneNodeError as err:
            self.get_logger().error(f'could not restore the controller: {err}')
            return ''
        return str(mode)

    def _save(self, settings: dict[str, float], result: IdentificationResult) -> str:
        """Write the applied settings to save_to, if set; why they were not saved, or ''."""
        path = self.get_parameter('save_to').value
        if not path:
            return ''
        # The controller's full name: a relative key would only match a controller in the root
        # namespace.
        controller = self.resolve_service_name(self._set_params.srv_name).rsplit('/', 1)[0]
        values = {**settings, **_identified(result)}
        rules_file = self.get_parameter('rules_file').value
        try:  # checked again: the file may have appeared, or been edited, since save_to was set
            write_owned(
                path,
                yaml.safe_dump({controller: {'ros__parameters': values}}, sort_keys=False),
                SETTINGS_KIND,
                inputs=(rules_file,) if rules_file else (),
            )
        except FileError as err:  # applied all the same: only their copy is missing
            self.get_logger().error(f'could not save the autotuned settings: {err}')
            return str(err)
        self.get_logger().info(f'saved the autotuned settings to {path}')
        return ''

    # --- controller parameters --------------------------------------------------------------
    def _controller_parameters(self, names: Sequence[str]) -> dict[str, object]:
        response = self._call(self._get_params, GetParameters.Request(names=list(names)))
        values = {
            name: _from_parameter_value(value) for name, value in zip(names, response.values)
        }
        missing = [name for name, value in values.items() if value is None]
        if missing:
            raise AutotuneNodeError(f"controller has no parameter(s) {', '.join(missing)}")
        return values

    def _set_controller(self, values: dict[str, object]) -> None:
        request = SetParametersAtomically.Request(
            parameters=[
                ParameterMsg(name=name, value=_to_parameter_value(value))
                for name, value in values.items()
            ]
        )
        result = self._call(self._set_params, request).result
        if not result.successful:
            raise AutotuneNodeError(f'controller refused {sorted(values)}: {result.reason}')

    def _discovery_wait_s(self, timeout_s: float) -> float:
        """``timeout_s``, or, for a node started less than MATCH_TIMEOUT_S ago, until then: its
        discovery may not have found the cell's other nodes yet (seen on a loaded machine: a cell
        autotuned as soon as it was up failed with the controller's services not available)."""
        return max(timeout_s, self._started_s + MATCH_TIMEOUT_S - time.monotonic())

    def _await_service(self, client, timeout_s: float, hint: str = '') -> None:
        """Wait up to ``timeout_s`` (:meth:`_discovery_wait_s`) for ``client``'s server;
        AutotuneNodeError naming the service (its full name) if none."""
        if not client.wait_for_service(timeout_sec=self._discovery_wait_s(timeout_s)):
            raise AutotuneNodeError(
                f'service {self.resolve_service_name(client.srv_name)} not available{hint}'
            )

    def _call(self, client, request):
        """Call a service from a request thread (never from the executor's sample callback),
        within ``service_timeout_s``, sending the request again while it is unanswered
        (`answers.call_resending`: a lost first answer cost a cell autotuned as soon as it was
        up its controller). The services called so are idempotent: the controller's parameters,
        read and set atomically, and the actuator's release and drive."""
        timeout_s = self.get_parameter('service_timeout_s').value
        self._await_service(client, timeout_s)
        try:
            return call_resending(client, request, timeout_s)
        except NotAnswered as err:
            raise AutotuneNodeError(str(err)) from None


def _identified(result: IdentificationResult) -> dict[str, float]:
    """The controller parameters IDENTIFIED_PARAMETERS from an identification."""
    return {name: getattr(result, name) for name in IDENTIFIED_PARAMETERS}


def _seconds_descriptor(description: str) -> ParameterDescriptor:
    """A duration in (0, MAX_WAIT_S] s; the range shows 0 inclusive, and the on-set check refuses
    it."""
    return ParameterDescriptor(
        description=f'{description}, s in (0, {MAX_WAIT_S:g}]',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=MAX_WAIT_S)],
    )


def _vouch_descriptor(description: str, default: float, high: float) -> ParameterDescriptor:
    """A vouching threshold of VOUCH_PARAMETERS in [0, high]: an integer range for a count."""
    if isinstance(default, int):
        return ParameterDescriptor(
            description=f'{description}; 0..{high:g}',
            integer_range=[IntegerRange(from_value=0, to_value=int(high), step=1)],
        )
    return ParameterDescriptor(
        description=f'{description}; in [0, {high:g}]',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=float(high))],
    )


def _check_save_to(path: str, rules_file: str) -> None:
    """Raise ValueError unless the settings can be saved at ``path``: a .yaml or .yml name in a
    writable folder, new or a settings file the autotune wrote and nobody edited since, and not
    the rules file."""
    if Path(path).suffix not in SAVE_SUFFIXES:
        raise ValueError(f'save_to: {path} must be a params file named *.yaml or *.yml')
    try:
        check_output(path, SETTINGS_KIND, inputs=(rules_file,) if rules_file else ())
    except NotOursError as err:
        raise ValueError(f'save_to: {err}; not overwritten: name a new file') from None
    except FileError as err:
        raise ValueError(f'save_to: {err}') from None


def _to_parameter_value(value: object) -> ParameterValue:
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))


def _from_parameter_value(value: ParameterValue) -> object:
    return {
        ParameterType.PARAMETER_STRING: value.string_value,
        ParameterType.PARAMETER_DOUBLE: value.double_value,
        ParameterType.PARAMETER_INTEGER: value.integer_value,
    }.get(value.type)


# How a process runs this node, alone (main) or with others (positioner_bringup's plant_host): a
# multi-threaded executor, as a 20-80 s request must not block the others.
NODE = AutotuneNode
EXECUTOR = 'multi'
HOST_SHARED = handover_kwargs  # in a host of whole cells, the sampler's states in-process
START_ERRORS: tuple[type[Exception], ...] = (RulesError, OSError, ValueError, ParameterException)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node alone (``ros2 run positioner_autotune positioner_autotune``)."""
    return run_node(NODE, argv, executor=EXECUTOR, errors=START_ERRORS)


if __name__ == '__main__':
    sys.exit(main())
