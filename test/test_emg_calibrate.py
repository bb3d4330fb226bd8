"""`dmp-impedance calibrate`: from a recording file and from a rosbag2 MCAP bag (no DDS needed)."""
from __future__ import annotations

import numpy as np
import pytest

from dmp_impedance.cli import main as cli_main
from dmp_impedance.emg.calibration import Calibration, calibrate_levels
from dmp_impedance.emg.estimator import StiffnessEstimator
from dmp_impedance.emg.sources import ActivationProfile, SyntheticEmg, save_recording
from dmp_impedance.robot.stiffness_map import load_mapping

FS = 2000.0
NAMES = ["biceps", "triceps", "forearm_flexor", "forearm_extensor"]


@pytest.fixture(scope="module")
def recording() -> np.ndarray:
    prof = ActivationProfile([0, 4, 4.5, 8, 8.5, 11, 11.5, 15, 15.5, 17],
                             [0.02, 0.02, 1.0, 1.0, 0.02, 0.02, 1.0, 1.0, 0.02, 0.02], loop=False)
    g = SyntheticEmg(FS, 4, prof, seed=9)
    return np.vstack([g.generate(20) for _ in range(int(17 * FS / 20))])


def test_calibrate_npz_detected_and_given(recording, tmp_path, capsys):
    save_recording(tmp_path / "rec.npz", recording, FS, NAMES)
    assert cli_main(["calibrate", str(tmp_path / "rec.npz"), "--out", str(tmp_path / "auto.yaml")]) == 0
    assert cli_main(["calibrate", str(tmp_path / "rec.npz"), "-o", str(tmp_path / "given.yaml"),
                     "--rest", "0:4", "--mvc", "4.5:8", "--mvc", "11.5:15"]) == 0
    out = capsys.readouterr().out
    assert "detected" in out and "given" in out and "wrote" in out
    auto, given = Calibration.load(tmp_path / "auto.yaml"), Calibration.load(tmp_path / "given.yaml")
    assert auto.channel_names == NAMES and auto.sample_rate_hz == FS
    assert given.segments["rest"] == [0.0, 4.0] and given.segments["mvc"] == [[4.5, 8.0], [11.5, 15.0]]
    np.testing.assert_allclose(auto.mvc, given.mvc, rtol=0.05)
    np.testing.assert_allclose(auto.rest, given.rest, rtol=0.2)
    ref = calibrate_levels(recording, FS, NAMES, rest=(0, 4), mvc=[(4.5, 8), (11.5, 15)],
                           filter_kwargs={"ma_ms": 50.0, "notch_hz": 50.0, "lp_hz": 2.0})
    np.testing.assert_allclose(given.mvc, ref.mvc, rtol=1e-12)  # the CLI is the pure function + I/O
    # the estimator loads the file and reads ~0 at rest, ~1 at maximal co-contraction
    est = StiffnessEstimator(FS, NAMES, load_mapping(), calibration=given)
    ps = [est.process_chunk(10**9 + k * 10_000_000, recording[k * 20:(k + 1) * 20]).p
          for k in range(recording.shape[0] // 20)]
    assert ps[int(3.5 * FS / 20)] < 0.05 and ps[int(7.5 * FS / 20)] > 0.85


def test_calibrate_npy_needs_rate_and_errors(recording, tmp_path, capsys):
    np.save(tmp_path / "rec.npy", recording)
    assert cli_main(["calibrate", str(tmp_path / "rec.npy"), "-o", str(tmp_path / "c.yaml")]) == 1
    assert "sample rate" in capsys.readouterr().err
    assert cli_main(["calibrate", str(tmp_path / "rec.npy"), "-o", str(tmp_path / "c.yaml"), "--sample-rate", "2000",
                     "--channel-names", ",".join(NAMES)]) == 0
    assert Calibration.load(tmp_path / "c.yaml").channel_names == NAMES
    assert cli_main(["calibrate", str(tmp_path / "nope.npz"), "-o", str(tmp_path / "c.yaml")]) == 1
    assert cli_main(["calibrate", str(tmp_path / "rec.npy"), "-o", str(tmp_path / "c.yaml"), "--sample-rate", "2000",
                     "--rest", "0:4", "--mvc", "16:40"]) == 1
    err = capsys.readouterr().err
    assert "not found" in err and "outside the recording" in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        cli_main(["calibrate", "x.npz", "-o", "c.yaml", "--rest", "5:1"])


def test_calibrate_from_bag(recording, tmp_path):
    pytest.importorskip("rclpy")
    from dmp_impedance.bags.writer import BagWriter
    from dmp_impedance.wire.serialization import encode
    from dmp_impedance.nodes.emg_msgs import StreamInfo, chunk_to_image

    bag_dir = tmp_path / "demo_bag"
    t0 = 1_700_000_000 * 10**9
    info = StreamInfo(FS, NAMES, "0-1,2-3", "mV", 20, 0.0, "synthetic")
    with BagWriter(bag_dir) as bag:
        bag.add_topic("/emg/raw/info", "diagnostic_msgs/msg/DiagnosticStatus")
        bag.add_topic("/emg/raw", "sensor_msgs/msg/Image")
        bag.add_topic("/robot/joint_states", "sensor_msgs/msg/JointState")
        bag.write("/emg/raw/info", t0, encode(info.to_msg("emg_publisher")))
        n = recording.shape[0] // 20
        order = list(range(n))
        order[100], order[101] = order[101], order[100]  # received out of order
        for k in order:
            stamp = t0 + k * 10_000_000
            data = encode(chunk_to_image(recording[k * 20:(k + 1) * 20], stamp))
            bag.write("/emg/raw", stamp + 2_000_000, data)
            if k == 500:
                bag.write("/emg/raw", stamp + 3_000_000, data)  # duplicate
    out = tmp_path / "calib.yaml"
    assert cli_main(["calibrate", str(bag_dir), "--out", str(out), "--rest", "0:4", "--mvc", "4.5:8",
                     "--mvc", "11.5:15"]) == 0
    from_bag = Calibration.load(out)
    ref = calibrate_levels(recording[: n * 20], FS, NAMES, rest=(0, 4), mvc=[(4.5, 8), (11.5, 15)],
                           filter_kwargs={"ma_ms": 50.0, "notch_hz": 50.0, "lp_hz": 2.0})
    assert from_bag.channel_names == NAMES and from_bag.sample_rate_hz == FS
    np.testing.assert_allclose(from_bag.mvc, ref.mvc, rtol=1e-12)
    np.testing.assert_allclose(from_bag.rest, ref.rest, rtol=1e-12)
    assert cli_main(["calibrate", str(bag_dir), "--out", str(out), "--topic", "/nothing"]) == 1


def test_calibrate_warns_without_a_true_rest(recording, tmp_path, capsys):
    """A recording whose quietest part is a relaxed but active arm (as in a demonstration: the
    tutor never rests) calibrates, but says that its 'rest' is not the noise floor."""
    save_recording(tmp_path / "rest.npz", recording, FS, NAMES)
    assert cli_main(["calibrate", str(tmp_path / "rest.npz"), "-o", str(tmp_path / "a.yaml")]) == 0
    assert "warning" not in capsys.readouterr().err
    prof = ActivationProfile([0, 4, 4.5, 8, 8.5, 11, 11.5, 15, 15.5, 17],
                             [0.3, 0.3, 1.0, 1.0, 0.3, 0.3, 1.0, 1.0, 0.3, 0.3], loop=False)
    g = SyntheticEmg(FS, 4, prof, seed=9)
    active = np.vstack([g.generate(20) for _ in range(int(17 * FS / 20))])
    save_recording(tmp_path / "active.npz", active, FS, NAMES)
    assert cli_main(["calibrate", str(tmp_path / "active.npz"), "-o", str(tmp_path / "b.yaml")]) == 0
    err = capsys.readouterr().err
    assert err.startswith("warning: no true rest segment") and "% of the maximal level" in err
    assert len(err.strip().splitlines()) == 1
