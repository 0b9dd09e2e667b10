"""References from scenarios: the capability-envelope policy, then the jerk-limited profile.

:func:`generate_reference` checks a scenario against the platform's capability envelope
(:mod:`mecanum_mpc.envelope`) under an :class:`EnvelopePolicy` (refuse, clip or pass), then
plans and samples it with Ruckig (:mod:`mecanum_mpc.reference_profile`, where the profile
itself is described: phase-synchronised velocity-interface transitions, the body-frame
reference along the planned heading). The envelope judges a scenario by that same profile, so
the layers run one way: reference_profile -> envelope -> reference, with no import at call
time between them.

:class:`Reference`, :class:`SampledReference` and :data:`MAX_REFERENCE_SAMPLES` are defined in
:mod:`mecanum_mpc.reference_profile` and available here as before.
"""

from __future__ import annotations

import enum
import math
import warnings

# The planner's library, reachable as ``reference.ruckig`` as before this module was split (a
# test stands a failing planner in for it there).
import ruckig  # noqa: F401

from mecanum_mpc.envelope import CapabilityEnvelope, capability_envelope
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform
from mecanum_mpc.reference_profile import (
    MAX_REFERENCE_SAMPLES,
    Reference,
    SampledReference,
    sample_profile,
)
from mecanum_mpc.scenario import Scenario

__all__ = [
    "MAX_REFERENCE_SAMPLES",
    "EnvelopePolicy",
    "Reference",
    "SampledReference",
    "generate_reference",
]


class EnvelopePolicy(enum.Enum):
    """What :func:`generate_reference` does with a scenario outside the capability envelope.

    ERROR: raise ``ValueError`` listing the violations (default). CLIP: scale the scenario into
    the envelope (:meth:`~mecanum_mpc.envelope.CapabilityEnvelope.clip`) and ``warnings.warn``.
    PASS: use it unchanged, for testing how controllers handle constraints at the limit.
    """

    ERROR = "error"
    CLIP = "clip"
    PASS = "pass"


def generate_reference(
    scenario: Scenario,
    dt: float,
    params: PlatformParams | Platform | None = None,
    policy: EnvelopePolicy = EnvelopePolicy.ERROR,
    *,
    envelope: CapabilityEnvelope | None = None,
) -> Reference:
    """Plan a scenario with Ruckig and sample it every ``dt`` seconds.

    Parameters
    ----------
    scenario : what to follow
    dt : sample (control) period [s], > 0
    params : platform whose capability envelope the scenario is checked against
        (default :class:`PlatformParams()`)
    policy : what to do if the scenario does not fit the envelope, see :class:`EnvelopePolicy`
    envelope : a :class:`~mecanum_mpc.envelope.CapabilityEnvelope` to check against instead of
        the default one of ``params``

    Raises
    ------
    ValueError
        Bad ``dt``; the scenario exceeds the envelope under ``EnvelopePolicy.ERROR``; Ruckig
        rejects a segment or the reference would have more than :data:`MAX_REFERENCE_SAMPLES`
        samples (the message names the scenario, its file and the segment).
    """
    if isinstance(dt, bool) or not isinstance(dt, float | int) or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    if not isinstance(policy, EnvelopePolicy):
        raise ValueError(f"policy must be an EnvelopePolicy, got {policy!r}")
    if policy is not EnvelopePolicy.PASS:
        env = envelope if envelope is not None else capability_envelope(params or PlatformParams())
        if not isinstance(env, CapabilityEnvelope):
            raise ValueError(f"envelope must be a CapabilityEnvelope, got {env!r}")
        violations = env.check(scenario)
        if violations and policy is EnvelopePolicy.ERROR:
            raise ValueError(
                f"scenario {scenario.label} exceeds the capability envelope: "
                + "; ".join(violations)
                + " (use EnvelopePolicy.CLIP or PASS to go on)"
            )
        if violations:
            clipped = env.clip(scenario)
            warnings.warn(
                f"scenario {scenario.label} clipped to the capability envelope "
                f"{clipped.description[len(scenario.description) :].strip()}: "
                + "; ".join(violations),
                stacklevel=2,
            )
            scenario = clipped
    # The bound is read here, at call time, so that it can be lowered for a test.
    return sample_profile(scenario, float(dt), MAX_REFERENCE_SAMPLES)
