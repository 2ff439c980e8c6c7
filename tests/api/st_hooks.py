"""Schemathesis hooks for tests/api/schemathesis.sh (loaded through
SCHEMATHESIS_HOOKS). Two things only, both documented in docs/api.md under
"Limits the schema cannot state":

1. The positive-data check ("a schema-valid request is accepted") skips the
   refusals of limits that depend on other fields or on the dome, which no
   static schema can state. Each is matched by the status, the `field` the
   daemon names and, where the field is shared, the message; everything
   else still fails the run. The server-error check likewise skips the
   507 of a take that does not fit the disk. A 503 `device` is a failure:
   the harness injects no device fault, so a device that does not answer
   is a fault of the simulator or of the daemon, to be found at its cause.
2. Schema-valid sessions are kept short: a take costs its length in real
   time on the simulated dome, and the maximum length at a given fps is one
   of those dynamic limits. Only positive cases are shortened, so every
   negative case reaches the daemon as generated.
"""

import os
import re
import sys

import schemathesis

# Planned takes the harness lets run, at most (frames at any fps).
MAX_FRAMES = 45
MAX_SECONDS = 0.5

# `field` values of 422 answers that come from dynamic limits.
DYNAMIC_FIELDS = {
    "exposure_us",  # shorter than the frame period at `fps`
    "duration.seconds",  # at least one frame period at `fps`
    "duration",  # step times fit u64 ns at `fps`; the maximum take length
    "photosensitivity_acknowledged",  # fully-lit flash rate from fps and fully_lit_every
    "cameras",  # ids of the dome's cameras
    "lights",  # ids of the dome's lights
    "pattern.k",  # at most the session's light count
    "pattern.strata",  # at most the session's light count
}
# `segments[i].end_frame`: inside the take's frames.
SEGMENT_FIELD = re.compile(r"^segments\[\d+\]\.end_frame$")
# Power, duty and level limits of a planned frame (dome and session limits).
# The daemon answers them with field `config` and "config: frame N: ...".
PLAN_LIMIT = re.compile(r"^(config: )?frame \d+: ")


def dynamic_refusal(response):
    """Whether `response` refuses a request for a dynamic limit."""
    if disk_space_refusal(response):
        return True
    if response.status_code != 422:
        return False
    try:
        body = response.json()
    except ValueError:
        return False
    field = body.get("field") or ""
    if field in DYNAMIC_FIELDS or SEGMENT_FIELD.match(field):
        return True
    return field == "config" and bool(PLAN_LIMIT.match(body.get("message") or ""))


def disk_space_refusal(response):
    """507 from the planner's disk check, which is a refusal, not a fault."""
    if response.status_code != 507:
        return False
    try:
        return (response.json().get("message") or "").startswith("the take needs ")
    except ValueError:
        return False


def log_dropped(failure, response):
    """With ST_FILTER_LOG set, one line per dropped failure: what and why."""
    path = os.environ.get("ST_FILTER_LOG")
    if not path:
        return
    try:
        body = response.json()
    except ValueError:
        body = {}
    with open(path, "a", encoding="utf-8") as out:
        out.write(f"{failure.code} {response.status_code} {body.get('field')}\n")


@schemathesis.hook
def filter_failure(context, failure, case, response):
    # Any 5xx is a "server error" to schemathesis. One is a documented
    # answer, not a fault: 507 for a take that does not fit the disk. A
    # 503 (a device that did not answer) is not dropped: nothing here
    # makes a device fail, so one that does is a finding.
    dropped = (failure.code == "ST202" and dynamic_refusal(response)) or (
        failure.code == "ST101" and disk_space_refusal(response)
    )
    if dropped:
        log_dropped(failure, response)
    return not dropped


def shorten(config):
    duration = config.get("duration")
    if not isinstance(duration, dict):
        return
    frames = duration.get("frames")
    # `30.0` is an integer to JSON Schema too.
    if isinstance(frames, (int, float)) and frames > MAX_FRAMES:
        duration["frames"] = 1 + int(frames) % MAX_FRAMES
    seconds = duration.get("seconds")
    if isinstance(seconds, (int, float)) and seconds > MAX_SECONDS:
        duration["seconds"] = MAX_SECONDS
    # Segments follow the take's new length or are dropped.
    if isinstance(config.get("segments"), list) and "frames" in duration:
        config["segments"] = [
            s
            for s in config["segments"]
            if isinstance(s, dict) and s.get("end_frame", 0) <= duration["frames"]
        ]


@schemathesis.hook("map_case").apply_to(operation_id="create_session")
def short_sessions(context, case):
    meta = case.meta
    if meta is not None and meta.generation.mode.is_positive and isinstance(case.body, dict):
        shorten(case.body)
    return case
