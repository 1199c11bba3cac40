"""The BehaviorTree.CPP v4 vocabulary of cabletree's composites and decorators, and its values.

Each cabletree composite and decorator maps to a BehaviorTree.CPP node where one behaves the
same, and otherwise to a custom node declared in ``<TreeNodesModel>``:

============================================  ==================================================
cabletree                                     BehaviorTree.CPP
============================================  ==================================================
``sequence`` memory true / false              ``Sequence`` / ``ReactiveSequence``
``selector`` memory true / false              ``Fallback`` / ``ReactiveFallback``
``parallel`` success_on_all (synchronised)    ``Parallel success_count="-1" failure_count="1"``
``parallel`` success_on_one                   ``Parallel success_count="1" failure_count="1"``
``parallel`` success_on_all, unsynchronised   ``ParallelUnsynchronised`` (custom)
``retry`` num_failures                        ``RetryUntilSuccessful num_attempts``
``repeat`` num_success                        ``Repeat num_cycles``
``timeout`` duration_s                        ``Timeout msec`` (``TimeoutSeconds duration_s``,
                                              custom, when not a whole number of ms)
``oneshot`` on_completion                     ``RunOnce then_skip="false"``
``oneshot`` on_successful_completion          ``OneShot policy`` (custom)
``inverter``                                  ``Inverter``
``failure_is_success``                        ``ForceSuccess``
``success_is_failure``                        ``ForceFailure``
``success_is_running``                        ``KeepRunningUntilFailure``
``failure_is_running``, ``running_is_*``      ``FailureIsRunning``, ``RunningIsFailure``,
                                              ``RunningIsSuccess`` (custom)
============================================  ==================================================

Loading also accepts ``SequenceWithMemory`` (as ``sequence`` with memory) and the custom
names of every status converter (``SuccessIsRunning``, ...). Values are written as
BehaviorTree.CPP writes them: ``true`` / ``false``, decimal numbers, lists joined by ``;``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from cabletree.behaviours import registry
from cabletree.trees.spec import NodeSpec
from cabletree.types import Pose

__all__ = [
    "BUILTIN_IDS",
    "CUSTOM_MODELS",
    "FROM_BTCPP",
    "ModelPort",
    "guess_value",
    "node_id",
    "spec_to_btcpp",
    "text_of",
    "type_text",
    "value_of",
]

BUILTIN_IDS = frozenset({
    "Sequence", "SequenceWithMemory", "ReactiveSequence", "Fallback", "ReactiveFallback",
    "Parallel", "RetryUntilSuccessful", "Repeat", "Timeout", "RunOnce", "Inverter",
    "ForceSuccess", "ForceFailure", "KeepRunningUntilFailure", "SubTree",
})
"""BehaviorTree.CPP's own nodes that cabletree uses: Groot2 knows them without a model."""


@dataclass(frozen=True)
class ModelPort:
    """A port of a node model in ``<TreeNodesModel>``."""

    name: str
    direction: str  # "input_port" or "output_port"
    type: str
    default: str | None = None
    doc: str = ""


CUSTOM_MODELS: dict[str, tuple[str, tuple[ModelPort, ...]]] = {
    "ParallelUnsynchronised": ("Control", ()),
    "TimeoutSeconds": ("Decorator", (ModelPort("duration_s", "input_port", "double",
                                               doc="seconds on the backend clock"),)),
    "OneShot": ("Decorator", (ModelPort("policy", "input_port", "std::string", "on_completion",
                                        "on_completion or on_successful_completion"),)),
    "SuccessIsRunning": ("Decorator", ()),
    "SuccessIsFailure": ("Decorator", ()),
    "FailureIsSuccess": ("Decorator", ()),
    "FailureIsRunning": ("Decorator", ()),
    "RunningIsFailure": ("Decorator", ()),
    "RunningIsSuccess": ("Decorator", ()),
}
"""The custom composites and decorators: ID -> (model category, ports)."""

FROM_BTCPP: dict[str, tuple[str, dict[str, Any], dict[str, str]]] = {
    "Sequence": ("sequence", {"memory": True}, {}),
    "SequenceWithMemory": ("sequence", {"memory": True}, {}),
    "ReactiveSequence": ("sequence", {"memory": False}, {}),
    "Fallback": ("selector", {"memory": True}, {}),
    "ReactiveFallback": ("selector", {"memory": False}, {}),
    "Parallel": ("parallel", {}, {}),  # success_count / failure_count: read by the source
    "ParallelUnsynchronised": ("parallel", {"policy": "success_on_all", "synchronise": False},
                               {}),
    "RetryUntilSuccessful": ("retry", {}, {"num_attempts": "num_failures"}),
    "Repeat": ("repeat", {}, {"num_cycles": "num_success"}),
    "Timeout": ("timeout", {}, {"msec": "duration_s"}),
    "TimeoutSeconds": ("timeout", {}, {"duration_s": "duration_s"}),
    "RunOnce": ("oneshot", {"policy": "on_completion"}, {}),  # then_skip: read by the source
    "OneShot": ("oneshot", {}, {"policy": "policy"}),
    "Inverter": ("inverter", {}, {}),
    "ForceSuccess": ("failure_is_success", {}, {}),
    "ForceFailure": ("success_is_failure", {}, {}),
    "KeepRunningUntilFailure": ("success_is_running", {}, {}),
    "SuccessIsRunning": ("success_is_running", {}, {}),
    "SuccessIsFailure": ("success_is_failure", {}, {}),
    "FailureIsSuccess": ("failure_is_success", {}, {}),
    "FailureIsRunning": ("failure_is_running", {}, {}),
    "RunningIsFailure": ("running_is_failure", {}, {}),
    "RunningIsSuccess": ("running_is_success", {}, {}),
}
"""BehaviorTree.CPP ID -> (cabletree keyword, options it implies, attribute -> option)."""

_TO_BTCPP = {"inverter": "Inverter", "failure_is_success": "ForceSuccess",
             "success_is_failure": "ForceFailure", "success_is_running": "KeepRunningUntilFailure",
             "failure_is_running": "FailureIsRunning", "running_is_failure": "RunningIsFailure",
             "running_is_success": "RunningIsSuccess"}


def spec_to_btcpp(kind: str, options: dict[str, Any]) -> tuple[str, dict[str, str]]:
    """The BehaviorTree.CPP node of a composite or decorator.

    Args:
        kind: the cabletree keyword (``sequence``, ``retry``, ...).
        options: its options, as loaded.

    Returns:
        The node's ID and its attributes (besides ``name``).
    """
    if kind == "sequence":
        return ("Sequence" if options["memory"] else "ReactiveSequence"), {}
    if kind == "selector":
        return ("Fallback" if options["memory"] else "ReactiveFallback"), {}
    if kind == "parallel":
        if options["policy"] == "success_on_one":
            return "Parallel", {"success_count": "1", "failure_count": "1"}
        if options.get("synchronise", True):
            return "Parallel", {"success_count": "-1", "failure_count": "1"}
        return "ParallelUnsynchronised", {}
    if kind == "retry":
        return "RetryUntilSuccessful", {"num_attempts": str(options["num_failures"])}
    if kind == "repeat":
        return "Repeat", {"num_cycles": str(options["num_success"])}
    if kind == "timeout":
        duration = float(options["duration_s"])
        msec = round(duration * 1000.0)
        if msec >= 1 and msec / 1000.0 == duration:
            return "Timeout", {"msec": str(msec)}
        return "TimeoutSeconds", {"duration_s": text_of(duration)}
    if kind == "oneshot":
        if options["policy"] == "on_completion":
            return "RunOnce", {"then_skip": "false"}
        return "OneShot", {"policy": options["policy"]}
    return _TO_BTCPP[kind], {}


def node_id(spec: NodeSpec) -> str:
    """The BehaviorTree.CPP ID a node is written as."""
    if spec.kind == "behaviour":
        return spec.target
    if spec.kind == "subtree":
        return "SubTree"
    return spec_to_btcpp(spec.kind, spec.options)[0]


# ----------------------------------------------------------------------------- values


def text_of(value: Any) -> str:
    """A value as an XML attribute: ``true`` / ``false``, numbers, lists joined by ``;``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Pose):
        return ";".join(text_of(float(v)) for v in value.to_array())
    if isinstance(value, list | tuple):
        return ";".join(text_of(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


_INT_RE = re.compile(r"^[+-]?\d+$")


def _scalar(text: str, tp: Any) -> Any:
    """``text`` as ``tp`` (bool, int, float, str), or ``text`` itself when it does not parse."""
    stripped = text.strip()
    if tp is bool:
        return {"true": True, "false": False}.get(stripped.lower(), text)
    if tp is int:
        return int(stripped) if _INT_RE.match(stripped) else text
    if tp is float:
        try:
            value = float(stripped)
        except ValueError:
            return text
        if _INT_RE.match(stripped):
            return int(stripped)  # as YAML reads it; the checks accept ints for floats
        return value if math.isfinite(value) or stripped.lower() in ("nan", "inf") else text
    return text


def value_of(text: str, tp: Any, length: int | None = None) -> Any:
    """An attribute's text as a value of ``tp``; left as text where it does not parse, so the
    checks report it as a value of the wrong type.

    Args:
        text: the attribute's value.
        tp: the type wanted (``Pose`` reads six numbers joined by ``;``).
        length: if set, a list of this many values of ``tp`` joined by ``;``.
    """
    if tp is Pose or length is not None:
        items = [_scalar(t, float if tp is Pose else tp) for t in text.split(";")]
        return items if all(not isinstance(i, str) for i in items) or tp is str else text
    return _scalar(text, tp)


def guess_value(text: str) -> Any:
    """A value of unknown type (a subtree port's constant or default): a boolean, an integer,
    a number, a list joined by ``;``, or else the text."""
    if ";" in text:
        items = [guess_value(t) for t in text.split(";")]
        return items if all(isinstance(i, int | float) for i in items) else text
    for tp in (bool, int, float):
        value = _scalar(text, tp)
        if not isinstance(value, str):
            return value
    return text


def type_text(tp: Any, length: int | None = None) -> str:
    """A type as BehaviorTree.CPP's models name it (``double``, ``std::string``, ...)."""
    base = {bool: "bool", int: "int", float: "double", str: "std::string"}.get(
        tp, registry.type_name(tp))
    return f"std::vector<{base}>" if length is not None else base
