"""Raw sEMG in bags: which topics hold it and the ``custom_data`` keys that say so.

Raw surface EMG is a person's biometric signal. A bag that holds it says so in its
``metadata.yaml`` ``custom_data`` (rosbag2 metadata v9: a string map), written by
``bag_recorder`` and recomputed by ``dmp-impedance bag filter``::

    dmp_impedance.contains_raw_semg: "true"          # or "false"
    dmp_impedance.privacy: "raw sEMG ... remove it before sharing: ..."
    dmp_impedance.filtered_out: "/emg/raw,/emg/raw/info"   # bag filter only: topics it removed
"""
from __future__ import annotations

import fnmatch
from typing import Iterable

RAW_SEMG_KEY = "dmp_impedance.contains_raw_semg"
PRIVACY_KEY = "dmp_impedance.privacy"
FILTERED_OUT_KEY = "dmp_impedance.filtered_out"
#: the exclude pattern that removes the raw sEMG streams (the signal and its info topic)
RAW_SEMG_PATTERN = "/emg/raw*"
_RAW_SEMG_TOPIC = "/emg/raw"
_IMAGE = "sensor_msgs/msg/Image"


def is_raw_semg(topic: str, type_name: str) -> bool:
    """``/emg/raw`` (in any namespace), or a ``sensor_msgs/Image`` on an ``/emg/raw*`` name."""
    if topic.endswith(_RAW_SEMG_TOPIC):  # /emg/raw, /robot1/emg/raw
        return True
    image = type_name in (_IMAGE, "sensor_msgs/Image")
    return image and (fnmatch.fnmatchcase(topic, RAW_SEMG_PATTERN)
                      or fnmatch.fnmatchcase(topic, "*" + RAW_SEMG_PATTERN))


def raw_semg_topics(topics: Iterable[tuple[str, str]]) -> list[str]:
    """The raw-sEMG topics among ``(name, type)`` pairs, sorted."""
    return sorted({name for name, type_name in topics if is_raw_semg(name, type_name)})


def semg_custom_data(topics: Iterable[tuple[str, str]]) -> dict[str, str]:
    """The ``contains_raw_semg`` flag and the ``privacy`` note for a bag with ``topics``."""
    raw = raw_semg_topics(topics)
    if raw:
        note = (f"raw sEMG on {','.join(raw)}: a person's biometric signal; share only with "
                f"their consent, or remove it first: dmp-impedance bag filter IN OUT "
                f"--exclude '{RAW_SEMG_PATTERN}'")
    else:
        note = "no raw sEMG topic (derived signals such as /stiffness/* may remain)"
    return {RAW_SEMG_KEY: "true" if raw else "false", PRIVACY_KEY: note}


def flagged_raw_semg(custom_data: dict[str, str]) -> bool | None:
    """The bag's own flag: True/False, None when the bag does not carry it."""
    value = custom_data.get(RAW_SEMG_KEY)
    if value is None:
        return None
    return str(value).strip().lower() == "true"
