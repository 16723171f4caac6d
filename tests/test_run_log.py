"""The run log: JSON lines per evaluation and member, and TensorBoard scalars that a resumed
run does not repeat."""

import glob
import json
import struct

import numpy as np

from roca_jax.run_log import RunLog


def events(folder):
    """Every TensorBoard event in ``folder``'s event files, the oldest file (by its first
    event's wall time) first: TFRecords of (length uint64, crc uint32, data, crc uint32)."""
    from tensorboardX.proto.event_pb2 import Event

    files = []
    for path in glob.glob(f"{folder}/events.out.tfevents.*"):
        data, i, found = open(path, "rb").read(), 0, []
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i:i + 8])
            event = Event()
            event.ParseFromString(data[i + 12:i + 12 + length])
            found.append(event)
            i += 12 + length + 4
        files.append(found)
    files.sort(key=lambda found: found[0].wall_time)
    return [e for found in files for e in found]


def chunk(c):
    return {"env_steps": np.array([16 * c, 16 * c]), "eval_return": np.array([c, -c], float)}


def test_a_resume_drops_later_rows_and_purges_their_tensorboard_points(tmp_path):
    log = RunLog(str(tmp_path), 2)
    log.truncate(-1)  # a new run: nothing to purge
    for c in (1, 2, 3):
        log.write(c, chunk(c))
    log.close()
    # The run crashed after evaluation 3; its last checkpoint is evaluation 2.
    log = RunLog(str(tmp_path), 2)
    log.truncate(2)
    log.write(3, chunk(3))
    log.close()
    rows = [json.loads(line) for line in open(tmp_path / "metrics.jsonl")]
    assert [(r["chunk"], r["seed"], r["env_steps"]) for r in rows] == [
        (1, 0, 16), (1, 1, 16), (2, 0, 32), (2, 1, 32), (3, 0, 48), (3, 1, 48)]
    seed1 = events(tmp_path / "tb" / "seed1")
    purges = [e.step for e in seed1 if e.HasField("session_log")
              and e.session_log.status == e.session_log.START]
    assert purges == [33]  # TensorBoard hides the first file's points at step 33 and later
    points = [(e.step, e.summary.value[0].simple_value) for e in seed1 if e.HasField("summary")]
    assert points == [(16, -1.0), (32, -2.0), (48, -3.0), (48, -3.0)]  # the last one stands


def test_figures_are_saved_as_palette_pngs_of_the_same_plot(tmp_path):
    """``save_figure``: at most 256 colours, the rendering's size, each pixel within a few
    levels of the full-colour rendering, and fewer bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from roca_jax.run_log import save_figure

    fig, ax = plt.subplots(figsize=(4, 3))
    x = np.linspace(0, 1, 200)
    ax.plot(x, np.sin(8 * x), "-", color="C0")
    ax.fill_between(x, np.sin(8 * x) - 0.2, np.sin(8 * x) + 0.2, alpha=0.2, color="C0")
    ax.plot(x, x, ":", color="C1")
    fig.savefig(tmp_path / "full.png", dpi=100)
    save_figure(fig, str(tmp_path / "small.png"), dpi=100)
    plt.close(fig)
    with Image.open(tmp_path / "small.png") as small, Image.open(tmp_path / "full.png") as full:
        assert small.mode == "P" and small.size == full.size == (400, 300)
        diff = np.abs(np.asarray(small.convert("RGB"), np.int16)
                      - np.asarray(full.convert("RGB"), np.int16))
    assert np.mean(diff) < 1.0 and np.percentile(diff, 99.9) <= 24
    assert (tmp_path / "small.png").stat().st_size < (tmp_path / "full.png").stat().st_size
