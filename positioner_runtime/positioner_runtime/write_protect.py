"""Write protection: a positioner's write-protect switch, as the read-only parameter
``write_protect``.

A node started with ``write_protect: true`` refuses every configuration write for as long as it
runs, each with a reason that starts with :data:`REASON_PREFIX`: a write of any of its parameters
(settings, mode, diagnostics thresholds, fault injections, file parameters, and ``use_sim_time``,
which rclpy would let any peer flip at run time and so stop every timer on the node's clock), and
whatever else a node refuses through :meth:`WriteProtection.refusal`: the autotune and signature
requests and goals, the simulator's drive services. What stays operable is what a positioner's
switch leaves open: the set point (``positioner/command``), every read (parameters, topics,
diagnostics), and the cancel services, which have nothing to cancel.

The parameter is read-only (``ParameterDescriptor.read_only``, checked by rclpy before any
callback), so no peer on the domain can lift it: it is set when the node starts (``-p
write_protect:=true``, a params file, ``positioner cell --write-protect``, the launch argument
``write_protect:=true``) and lifted only by restarting the node without it, which takes the host,
not the domain. Values given at start (``use_sim_time:=true`` among them) are declarations, which
the protection lets through: it refuses writes of parameters already declared.

The core (:class:`WriteProtection`) needs nothing of ROS and is tested without it;
:func:`declare_write_protect`, the one part that takes a node (and rcl_interfaces' messages), wires
it to one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from positioner_runtime.rate_limit import RateLimitedLog

PARAMETER = 'write_protect'
#: Every refusal of the protection starts so, whatever refused it.
REASON_PREFIX = 'write protected'
DESCRIPTION = (
    'true: refuse every parameter write, autotune and signature request and drive service of this '
    'node (the set point stays operable); read-only: set at start, lifted only by a restart'
)


class WriteProtection:
    """Whether a node is write protected, and the reason each refusal gives."""

    def __init__(self, on: bool, log: Callable[[str], object] = lambda _line: None) -> None:
        """``log`` gets each refusal's reason (a :class:`RateLimitedLog`: a peer decides how many
        there are)."""
        self.on, self._log = on, log

    def refusal(self, what: str) -> str:
        """Why ``what`` (e.g. ``actuator/charge``) is refused, logged; '' when not protected."""
        if not self.on:
            return ''
        reason = (
            f'{REASON_PREFIX}: {what} refused; this node was started with {PARAMETER}: true, '
            'which cannot be changed while it runs'
        )
        self._log(reason)
        return reason

    def parameters_refusal(self, names: Iterable[str], declared: Callable[[str], bool]) -> str:
        """Why setting the parameters ``names`` is refused ('' if it is not): any of them already
        ``declared``; a declaration (the node's own, with its start-up value) passes."""
        written = [name for name in names if declared(name)]
        return self.refusal(f"setting {', '.join(written)}") if written else ''


def declare_write_protect(
    node,
    log: Callable[[str], object] | None = None,
    *,
    like: WriteProtection | None = None,
) -> WriteProtection:
    """Declare ``write_protect`` on ``node`` (an rclpy Node) and, when true, refuse every later
    parameter write; the protection, for the node's other refusals.

    Call it after the node added its own on-set callbacks: rclpy runs the last one added first and
    stops at the first refusal, so a protected write never reaches the node's own checks (which may
    open a file) nor rclpy's time source, which switches the clock from within its on-set callback.
    ``log`` gets each refusal (default: the node's warnings, at most one a second). ``like``: a
    hidden part of a node (the autotune's sampler, which carries its /clock) takes its owner's
    protection, whatever its own parameter overrides say.
    """
    on = node.declare_parameter(
        PARAMETER,
        False if like is None else like.on,
        ParameterDescriptor(description=DESCRIPTION, read_only=True),
        ignore_override=like is not None,
    ).value
    protection = WriteProtection(on, log or RateLimitedLog(node.get_logger().warning))
    if on:

        def check(parameters) -> SetParametersResult:
            reason = protection.parameters_refusal(
                (parameter.name for parameter in parameters), node.has_parameter
            )
            return SetParametersResult(successful=not reason, reason=reason)

        node.add_on_set_parameters_callback(check)
    return protection
