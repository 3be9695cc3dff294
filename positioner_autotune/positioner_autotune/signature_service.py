"""The valve signature test on request: services ``signature`` and ``signature/cancel`` of the
autotune node.

The sweep is :class:`~positioner_autotune.signature.SignatureSweep`, fed from the autotune's 400 Hz
sampler (its events-executor thread, as Algorithm 1 is); each sample's drive is published at once
as the manual drive (``positioner/manual_drive``), which the controller, in MANUAL, forwards to the
actuator as it comes, with the actuator's drive source on the controller's drive. Nothing is
forced, so there is no lease to renew; a sample under another drive source (the fail action,
someone forcing) fails the sweep. Around it the cell is kept as the autotune keeps it: refused
while the controller is out of service, one experiment at a time (the autotune's lock), and
whatever happens (failure, cancel, a lost sensor, a stop signal) the hold drive published, the
controller's mode (unless someone changed it meanwhile) and the actuator's drive source restored as
they were.
"""

from __future__ import annotations

import math
import threading
import time

from rclpy.callback_groups import ReentrantCallbackGroup
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from positioner_autotune.errors import SignatureError
from positioner_autotune.signature import Branch, SignatureConfig, SignatureSweep
from positioner_runtime.names import (
    MANUAL_DRIVE_TOPIC,
    SIGNATURE_CANCEL_SERVICE,
    SIGNATURE_SERVICE,
)
from positioner_runtime.cdr import StateSample
from positioner_runtime.timestamps import stamp_s
from positioner_msgs.msg import ActuatorState
from positioner_msgs.srv import Signature
from positioner_runtime.drive_services import DRIVE_SERVICES, source_name
from positioner_runtime.streams import STREAM_QOS

MAX_BRANCH_SAMPLES = 1000
"""Each branch of the response is decimated to this many samples: enough for the plot, small on the
wire."""
SERVICE_OF_SOURCE = {source: name for name, source in DRIVE_SERVICES.items()}
"""The drive service that puts each ActuatorState.drive_source back in force."""


class SignatureService:
    """Serves the signature test for an :class:`~positioner_autotune.autotune_node.AutotuneNode`,
    through its sampler, its controller clients and its lock."""

    def __init__(self, node) -> None:
        self._node = node
        self._sampler = node._sampler
        self._drive_pub = self._sampler.create_publisher(Float64, MANUAL_DRIVE_TOPIC, STREAM_QOS)
        self._sweep: SignatureSweep | None = None
        group = ReentrantCallbackGroup()
        node.create_service(Signature, SIGNATURE_SERVICE, self._on_request, callback_group=group)
        node.create_service(
            Trigger, SIGNATURE_CANCEL_SERVICE, self._on_cancel, callback_group=group
        )

    def _on_cancel(self, _request, response: Trigger.Response) -> Trigger.Response:
        response.success = self.cancel()
        response.message = (
            'cancelling the signature test' if response.success else 'no signature test running'
        )
        return response

    def cancel(self) -> bool:
        """Cancel the running sweep (its request then restores the cell); whether one ran."""
        sweep = self._sweep
        if sweep is None:
            return False
        sweep.cancel()
        return not sweep.done or sweep.error is not None

    def _on_request(
        self, request: Signature.Request, response: Signature.Response
    ) -> Signature.Response:
        started = time.monotonic()
        try:
            sweep = SignatureSweep(
                SignatureConfig(ramp_kpa_s=request.ramp_kpa_s), request.area_cm2
            )
        except SignatureError as err:
            return _fail(response, f'refused: {err}', 0.0)
        node = self._node
        refusal = node._refusal('signature test')
        if refusal:
            return _fail(response, refusal, 0.0)
        try:
            return self._run(sweep, response, started)
        finally:
            node._busy.release()

    def _run(
        self, sweep: SignatureSweep, response: Signature.Response, started: float
    ) -> Signature.Response:
        node, sampler = self._node, self._sampler
        stale_s = node.get_parameter('stale_input_s').value
        sampler.start_stream()
        try:
            try:
                previous_mode = node._controller_parameters(('mode',))['mode']
                refusal = node._mode_refusal(previous_mode)
                if refusal:
                    return _fail(response, refusal, 0.0, str(previous_mode))
                node._await_first_sample(stale_s)
            except Exception as err:  # AutotuneNodeError; nothing has been changed yet
                return _fail(
                    response,
                    f'nothing changed: {err}',
                    time.monotonic() - started,
                    str(previous_mode),
                )
            previous_source = SERVICE_OF_SOURCE.get(sampler.latest.drive_source, 'release')
            self._sweep, finished, last_sample = sweep, threading.Event(), [time.monotonic()]
            on_controller = [False]  # a sample under the controller's drive seen since the release
            node.get_logger().info(
                f'signature test started (controller was {previous_mode!r}, '
                f'drive source {previous_source!r})'
            )
            mode = previous_mode
            try:
                node._enter_experiment_mode()
                node._call(
                    sampler.drive['release'], Trigger.Request()
                )  # the drive published here acts

                def feed(msg: StateSample) -> None:
                    if msg.drive_source == ActuatorState.CONTROLLER:
                        on_controller[0] = True
                    elif on_controller[0] and not sweep.done:
                        sweep.abort(
                            f"the actuator left the controller's drive for "
                            f'{source_name(msg.drive_source)} during the '
                            f'{sweep.phase.value} phase (its fail action, or someone '
                            'forcing it)'
                        )
                    if math.isfinite(msg.travel_mm):
                        last_sample[0] = time.monotonic()
                    self._drive_pub.publish(
                        Float64(
                            data=sweep.update(
                                stamp_s(msg.header.stamp),
                                msg.travel_mm,
                                msg.chamber_pressure_kpa,
                                msg.supply_pressure_kpa,
                            )
                        )
                    )
                    if sweep.done:
                        finished.set()

                sampler.sample_hook = feed
                while not finished.wait(0.05):
                    if time.monotonic() - last_sample[0] > stale_s:
                        raise SignatureError(
                            f'no actuator/state with a finite travel for {stale_s:g} s during the '
                            f'{sweep.phase.value} phase: actuator or its sensor lost'
                        )
                if sweep.error is not None:
                    raise sweep.error
            except Exception as err:  # SignatureError, AutotuneNodeError: restore below, report
                return _fail(
                    response,
                    f'signature test failed: {err}; controller restored',
                    time.monotonic() - started,
                    mode,
                )
            finally:
                sampler.sample_hook = None
                self._sweep = None
                self._drive_pub.publish(Float64(data=0.0))  # the hold drive until the mode is back
                mode = self._restore(previous_mode, previous_source)
        finally:
            sampler.stop_stream()
        return _fill(response, sweep.report, time.monotonic() - started, mode)

    def _restore(self, mode: object, source: str) -> str:
        """The controller's mode (unless someone changed it meanwhile) and the drive source back;
        the mode the controller is left in ('' when it could not be reached)."""
        node = self._node
        try:
            mode = node._mode_after(mode)
            node._set_controller({'mode': mode})
        except Exception as err:  # AutotuneNodeError
            node.get_logger().error(
                f'could not restore the controller after the signature test: {err}'
            )
            mode = ''
        try:
            node._call(self._sampler.drive[source], Trigger.Request())
        except Exception as err:  # AutotuneNodeError
            node.get_logger().error(f'could not restore the drive source {source!r}: {err}')
        return str(mode)


def _fail(
    response: Signature.Response, message: str, duration_s: float, mode: str = ''
) -> Signature.Response:
    response.success, response.message, response.duration_s = False, message, duration_s
    response.controller_mode = mode
    for name in (
        'x1_mm',
        'x2_mm',
        'ramp_kpa_s',
        'hysteresis_pct',
        'friction_kpa',
        'friction_n',
        'bench_low_kpa',
        'bench_high_kpa',
        'travel_start_kpa',
        'travel_end_kpa',
    ):
        setattr(response, name, math.nan)
    return response


def _fill(
    response: Signature.Response, report, duration_s: float, mode: str
) -> Signature.Response:
    nan = math.nan
    bench = report.bench_kpa or (nan, nan)
    response.success, response.duration_s, response.controller_mode = True, duration_s, mode
    response.x1_mm, response.x2_mm, response.ramp_kpa_s = (
        report.x1_mm,
        report.x2_mm,
        report.ramp_kpa_s,
    )
    for name in (
        'hysteresis_pct',
        'friction_kpa',
        'friction_n',
        'travel_start_kpa',
        'travel_end_kpa',
    ):
        value = getattr(report, name)
        setattr(response, name, nan if value is None else value)
    response.bench_low_kpa, response.bench_high_kpa = bench
    response.absent_reason = report.absent_reason
    for prefix, branch in (('rising', report.rising), ('falling', report.falling)):
        t_s, travel_pct, pressure_kpa = _decimated(branch)
        setattr(response, f'{prefix}_t_s', t_s)
        setattr(response, f'{prefix}_travel_pct', travel_pct)
        setattr(response, f'{prefix}_pressure_kpa', pressure_kpa)
    response.message = (
        f'signature: hysteresis {report.hysteresis_pct:.2f} % of x1..x2, friction '
        f'{report.friction_kpa:.2f} kPa, bench {bench[0]:.1f}-{bench[1]:.1f} kPa'
        if report.hysteresis_pct is not None
        else f'signature: x1 {report.x1_mm:.3f} mm, x2 {report.x2_mm:.3f} mm; '
        f'{report.absent_reason}'
    )
    return response


def _decimated(branch: Branch) -> tuple[list[float], ...]:
    step = max(1, math.ceil(len(branch.t_s) / MAX_BRANCH_SAMPLES))
    return tuple(
        a[::step].astype(float).tolist()
        for a in (branch.t_s, branch.travel_pct, branch.pressure_kpa)
    )
