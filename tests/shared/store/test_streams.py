"""Stream buffers: the batch fast path gives the model's rows, and bad messages are refused one by one."""

from __future__ import annotations

import json

import numpy as np

from services.skill_learning import feed
from shared.store.streams import StreamBuffer, stream_of_subject


def _payloads(stream: str) -> tuple[str, list[bytes]]:
    msgs = [m for m in feed.cell_messages(0.2, start=1.7e9, seed=3) if m.stream == stream]
    found = stream_of_subject(msgs[0].subject)
    assert found is not None
    return found[0], [m.payload for m in msgs]


def _one_by_one(key: str, data: list[bytes]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    found = stream_of_subject("aramis.gateway." + key)
    assert found is not None
    buf, refused = StreamBuffer(key), []
    for seq, one in enumerate(data, start=1):
        try:
            buf.add(found[1], one, seq)
        except Exception:
            refused.append(seq)
    t, v = buf.arrays()
    return t, v, refused


def test_batches_give_the_models_rows_bit_for_bit() -> None:
    for stream in ("arm.arm1.measured_js", "arm.arm2.measured_cp", "arm.arm3.measured_cf", "master.left.pose"):
        key, data = _payloads(stream)
        kind = stream_of_subject("aramis.gateway." + key)
        assert kind is not None
        buf = StreamBuffer(key)
        assert buf.add_many(kind[1], data, list(range(1, len(data) + 1))) == []
        t, v = buf.arrays()
        t_ref, v_ref, _ = _one_by_one(key, data)
        assert t.tobytes() == t_ref.tobytes() and np.ascontiguousarray(v).tobytes() == v_ref.tobytes()
        assert (buf.seq_first, buf.seq_last) == (1, len(data))


def test_bad_messages_are_refused_alone_with_their_sequence() -> None:
    key, data = _payloads("arm.arm2.measured_cp")
    kind = stream_of_subject("aramis.gateway." + key)
    assert kind is not None
    bad = list(data)
    m = json.loads(bad[3])
    m["tip"]["orientation"] = [1.0, 0.1, 0.0, 0.0]  # not a unit quaternion
    bad[3] = json.dumps(m).encode()
    bad[7] = bad[7].replace(b'"stamp":', b'"stamp":-', 1)  # negative time stamp
    bad[9] = bad[9][:-1] + b',"extra":1}'
    half = bad[11][: len(bad[11]) // 2]
    bad[11], bad[12] = half + b"}", b"{" + bad[12]  # two broken halves must not pass as messages
    buf = StreamBuffer(key)
    refused = [seq for seq, _ in buf.add_many(kind[1], bad, list(range(1, len(bad) + 1)))]
    assert refused == [4, 8, 10, 12, 13]
    t, v = buf.arrays()
    t_ref, v_ref, ref_refused = _one_by_one(key, bad)
    assert ref_refused == refused and t.tobytes() == t_ref.tobytes() and v.tobytes() == v_ref.tobytes()
    assert t.shape[0] == len(data) - 5 and (buf.seq_first, buf.seq_last) == (1, len(data))


def test_a_changed_joint_count_is_refused_per_message() -> None:
    key, data = _payloads("arm.arm1.measured_js")
    kind = stream_of_subject("aramis.gateway." + key)
    assert kind is not None
    buf = StreamBuffer(key)
    assert buf.add_many(kind[1], data[:5], [1, 2, 3, 4, 5]) == []
    m = json.loads(data[5])
    m["setpoint"], m["measured"] = m["setpoint"][:5], m["measured"][:5]
    later = [json.dumps(m).encode(), *data[6:8]]
    refused = buf.add_many(kind[1], later, [6, 7, 8])
    assert [seq for seq, _ in refused] == [6] and "columns" in refused[0][1].message
    assert buf.count == 7 and buf.seq_last == 8


def test_the_gateways_tick_is_a_column_and_takes_the_fast_path() -> None:
    key, data = _payloads("arm.arm1.measured_js")
    kind = stream_of_subject("aramis.gateway." + key)
    assert kind is not None
    ticked = []
    for i, one in enumerate(data):
        m = json.loads(one)
        m["tick"] = 1000 + 2 * i
        ticked.append(json.dumps(m).encode())
    fast = kind[1].fast_rows(ticked)
    assert fast is not None and fast[2][-1] == "tick"
    assert np.array_equal(fast[1][:, -1], 1000 + 2 * np.arange(len(data)))
    assert kind[1].fast_rows(data) is not None  # the publishers' "tick": null is the fast path's too
    buf = StreamBuffer(key)
    assert buf.add_many(kind[1], ticked, list(range(1, len(ticked) + 1))) == []
    t, v = buf.arrays()
    t_ref, v_ref, refused = _one_by_one(key, ticked)
    assert refused == [] and t.tobytes() == t_ref.tobytes() and np.ascontiguousarray(v).tobytes() == v_ref.tobytes()
    assert buf.add_many(kind[1], data[:1], [len(ticked) + 1])[0][1].message.count("columns") == 1  # no tick: refused
