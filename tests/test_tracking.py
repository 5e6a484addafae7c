"""history.csv: rows as they come, a resumed run appends without duplicating steps, a torn
line is dropped, other columns refused, atomic on close; TensorBoard scalars through the
progress hook."""

import numpy as np
import pytest

from vger_jax.progress import ProgressBar, combine
from vger_jax.tracking import HistoryError, HistoryWriter, read_history, tensorboard_writer


def test_rows_are_readable_while_the_run_goes_and_after_close(tmp_path):
    path = tmp_path / "history.csv"
    h = HistoryWriter(path, ["loss", "fit"])
    h.append(1, {"loss": 0.5, "fit": 0.25})
    h.append(2, loss=0.4)  # a missing scalar is an empty cell
    live = read_history(path)
    assert live["step"].tolist() == [1, 2] and live["loss"].tolist() == [0.5, 0.4] and np.isnan(live["fit"][1])
    assert h.extend([3, 4], [[0.3, 0.1], [float("nan"), float("inf")]]) == 2
    h.close()
    done = read_history(tmp_path)  # a folder means its history.csv
    assert done["step"].tolist() == [1, 2, 3, 4]
    assert np.isnan(done["loss"][3]) and done["fit"][3] == np.inf
    assert np.all(np.diff(done["wall_time"]) >= 0) and done["wall_time"][0] > 1.6e9
    assert path.read_text().splitlines()[0] == "step,wall_time,loss,fit"


def test_a_resumed_run_appends_without_duplicating_steps(tmp_path):
    path = tmp_path / "history.csv"
    first = HistoryWriter(path, ["loss"])
    for step in range(1, 8):
        first.append(step, loss=1.0 / step)
    first._file.write("8,17")  # the process died mid-line
    first._file.flush()
    # The checkpoint holds step 5: steps 6 and 7 will run again, the torn line is dropped.
    resumed = HistoryWriter(path, ["loss"], resume_from_step=5)
    assert resumed.last_step == 5
    assert resumed.append(5, loss=0.2) is False  # already recorded
    for step in range(6, 10):
        assert resumed.append(step, loss=1.0 / step)
    resumed.close()
    h = read_history(path)
    assert h["step"].tolist() == list(range(1, 10))
    assert h["loss"] == pytest.approx([1.0 / s for s in range(1, 10)])
    # Without resume_from_step every complete row is kept.
    again = HistoryWriter(path, ["loss"])
    assert again.last_step == 9 and again.append(9, loss=0.0) is False
    again.close()


def test_fit_chunks_resume_from_the_checkpoint_step(tmp_path):
    """fit_udf's on_chunk(step, losses): a second process resuming from step 4 (its first
    chunk is steps 5..6) replaces the rows after 4 that the first process wrote."""
    path = tmp_path / "history.csv"
    first = HistoryWriter(path, ["loss", "fit"])
    first.on_chunk(2, np.array([[1.0, 0.1], [0.9, 0.1]]))
    first.on_chunk(4, np.array([[0.8, 0.1], [0.7, 0.1]]))
    first.on_chunk(6, np.array([[0.6, 0.1], [0.5, 0.1]]))  # written, but the checkpoint holds step 4
    resumed = HistoryWriter(path, ["loss", "fit"])
    resumed.on_chunk(6, np.array([[0.61, 0.1], [0.51, 0.1]]))
    resumed.on_chunk(8, np.array([[0.4, 0.1], [0.3, 0.1]]))
    resumed.close()
    h = read_history(path)
    assert h["step"].tolist() == list(range(1, 9))
    assert h["loss"].tolist() == [1.0, 0.9, 0.8, 0.7, 0.61, 0.51, 0.4, 0.3]


def test_other_columns_and_bad_rows_are_refused_with_the_file_named(tmp_path):
    path = tmp_path / "history.csv"
    HistoryWriter(path, ["loss"]).close()
    with pytest.raises(HistoryError, match="history.csv: its columns"):
        HistoryWriter(path, ["loss", "eik"])
    path.write_text("step,wall_time,loss\n1,2.0,abc\n")
    with pytest.raises(HistoryError, match="line 2: not a number"):
        HistoryWriter(path, ["loss"])
    with pytest.raises(ValueError, match="unknown history columns"):
        HistoryWriter(tmp_path / "b.csv", ["loss"]).append(1, eik=1.0)
    with pytest.raises(ValueError, match="distinct"):
        HistoryWriter(tmp_path / "c.csv", ["step"])


def test_the_history_is_a_progress_fn_and_tensorboard_gets_the_same_scalars(tmp_path):
    tbx = pytest.importorskip("tensorboardX")
    from tensorboardX.event_file_writer import EventFileWriter  # noqa: F401  (the writer exists)

    history = HistoryWriter(tmp_path / "history.csv", ["loss"])
    writer = tensorboard_writer(tmp_path / "tb")
    hook = combine(ProgressBar("fit", disable=True, writer=writer, tag_prefix="udf/"), history)
    for step in (10, 20, 30):
        hook(step, 30, {"loss": 1.0 / step})
    history.close()
    writer.close()
    assert read_history(tmp_path / "history.csv")["step"].tolist() == [10, 20, 30]
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert len(events) == 1
    from tensorboardX.proto import event_pb2

    data = events[0].read_bytes()
    # TFRecord framing: u64 length, u32 crc, payload, u32 crc.
    scalars, offset = [], 0
    while offset < len(data):
        n = int.from_bytes(data[offset : offset + 8], "little")
        event = event_pb2.Event.FromString(data[offset + 12 : offset + 12 + n])
        offset += 12 + n + 4
        scalars += [(v.tag, event.step, v.simple_value) for v in event.summary.value]
    assert scalars == [("udf/loss", s, pytest.approx(1.0 / s)) for s in (10, 20, 30)]
    assert tbx.__version__
