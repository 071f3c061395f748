"""Size and time estimates of the work a request asks for, and the limits they are held to.

Every planner, backend and campaign that allocates in proportion to its settings offers one
estimate of its cost beside the code that allocates (``Backend.size_estimate``, the deadline
planner's, ``CampaignPlan.size_estimate``). The loader and the API compare it with the limits
here before anything is built, and refuse with one line naming the estimate and the limit
(:func:`refusal`).

Limits (each raised by its environment variable):

* :data:`MEMORY_ENV` (``UAVTRACK_MAX_NLP_GB``, default 4): GB of memory one build (or a campaign's
  task graph) may take;
* :data:`TIME_ENV` (``UAVTRACK_MAX_BUILD_S``, default 900): s one build may take before the
  first step (and a benchmark in all);
* :data:`DISK_ENV` (``UAVTRACK_MAX_CAMPAIGN_GB``, default 100): GB of results a campaign may write.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

MEMORY_ENV = "UAVTRACK_MAX_NLP_GB"
TIME_ENV = "UAVTRACK_MAX_BUILD_S"
DISK_ENV = "UAVTRACK_MAX_CAMPAIGN_GB"
DEFAULT_MEMORY_GB = 4.0
DEFAULT_SECONDS = 900.0
DEFAULT_DISK_GB = 100.0


@dataclass(frozen=True)
class SizeEstimate:
    """What one build (or campaign) is estimated to take.

    memory_gb : GB of memory at its peak.
    seconds : s of wall time before the first step (a build) or in all (a campaign; may be nan).
    basis : the settings it grows with, for the message (``"horizon x stage_span x n"``).
    disk_gb : GB written (campaigns; 0 for a build).
    """

    memory_gb: float
    seconds: float
    basis: str
    disk_gb: float = 0.0
    time_words: str = "to build"


@dataclass(frozen=True)
class Work:
    """One piece of work a planner will do, with its estimate (see :func:`refusal`)."""

    where: str
    what: str
    estimate: SizeEstimate | None
    advice: str

    def problem(self) -> str | None:
        """The one-line refusal if the estimate exceeds a limit, else None."""
        return refusal(self.where, self.what, self.estimate, self.advice)


def _limit(env: str, default: float) -> float:
    text = os.environ.get(env, "").strip()
    try:
        value = float(text) if text else default
    except ValueError:
        value = default
    return value if math.isfinite(value) and value > 0 else default


def memory_limit_gb() -> float:
    """The largest estimated build memory accepted (GB): ``$UAVTRACK_MAX_NLP_GB``, default 4."""
    return _limit(MEMORY_ENV, DEFAULT_MEMORY_GB)


def time_limit_s() -> float:
    """The longest estimated build accepted (s): ``$UAVTRACK_MAX_BUILD_S``, default 900."""
    return _limit(TIME_ENV, DEFAULT_SECONDS)


def disk_limit_gb() -> float:
    """The most results a campaign may write (GB): ``$UAVTRACK_MAX_CAMPAIGN_GB``, default 100."""
    return _limit(DISK_ENV, DEFAULT_DISK_GB)


def duration_text(seconds: float) -> str:
    """``"1.9 h"``, ``"12 min"`` or ``"40 s"``."""
    if not math.isfinite(seconds):
        return "an unknown time"
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 60:.0f} min" if seconds >= 120 else f"{seconds:.0f} s"


def refusal(where: str, what: str, estimate: SizeEstimate | None, advice: str) -> str | None:
    """One line refusing ``estimate`` if it exceeds a limit, else None.

    where : the settings as written (``"[nmpc] horizon = 200, stage_span = 100"``).
    what : the work (``"with 2 UAV(s) building the NLP"``).
    advice : how to ask for less (``"shorten the look-ahead"``).
    """
    if estimate is None:
        return None
    memory, disk, seconds = memory_limit_gb(), disk_limit_gb(), time_limit_s()
    head = f"{where}: {what} would take about {estimate.memory_gb:.1f} GB of memory"
    if math.isfinite(estimate.seconds):
        head += f" and {duration_text(estimate.seconds)}"
    if estimate.disk_gb:
        head += f" and write {estimate.disk_gb:.1f} GB"
    head += f" (estimated from {estimate.basis})"
    if estimate.memory_gb > memory:
        return f"{head}; the limit is {memory:g} GB: {advice}, or raise the limit with the environment variable {MEMORY_ENV}=<GB>"
    if estimate.disk_gb > disk:
        return f"{head}; the limit is {disk:g} GB written: {advice}, or raise the limit with the environment variable {DISK_ENV}=<GB>"
    if estimate.seconds > seconds and not estimate.disk_gb:
        return (f"{head}; the limit is {duration_text(seconds)} {estimate.time_words}: {advice}, or raise the "
                f"limit with the environment variable {TIME_ENV}=<s>")
    return None
