"""The README's label commands (GTRS / ZTRS, WoTE, GoalFlow) run as written, in a shell, on a one-log world laid
out like the consumers' install docs; the files land at their default config paths, load as they load them, and
hold what each consumer's own label generator wrote for the same world and vocabulary (``tests/data/consumer_oracles``:
their outputs, made by running their code outside this repository; see the README there)."""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"
ORACLES = Path(__file__).resolve().parent / "data" / "consumer_oracles"
GTRS_KEYS = {"no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance",
             "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort", "pdm_score"}
WOTE_ATOL = 1e-11  # float64 both; WoTE's LQR fit runs through torch (bmm, inverse), ours through NumPy


def label_commands() -> str:
    """The first bash block of the README's label section, verbatim."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Using clear-data labels"):]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


def oracle(name: str) -> dict[str, dict[str, np.ndarray]]:
    """A generator's output as packed: token → key → array (``stride`` aside)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(ORACLES / f"{name}.npz") as data:
        for item in data.files:
            token, _, key = item.partition("/")
            out.setdefault(token, {})[key or "array1"] = data[item]
    return out


def test_readme_label_commands_run_as_written(tmp_path):
    from clear_data.trajectory.kinematic import sample_trajectories
    from pipelines.synth import SynthConfig, run

    world, openscene, devkit, wote = tmp_path / "world", tmp_path / "dataset", tmp_path / "navsim", tmp_path / "WoTE"
    run(SynthConfig(out=world, logs=1, seed=11, images=False))
    (openscene / "navsim_logs").mkdir(parents=True)
    (world / "navsim_logs" / "synthetic").rename(openscene / "navsim_logs" / "trainval")
    vocab = sample_trajectories(8192, seed=0, num_poses=40, dt_s=0.1).poses.astype(np.float32)  # (8192, 40, 3) 10 Hz
    for path, array in ((devkit / "traj_final" / "8192.npy", vocab),
                        (wote / "dataset/extra_data/planning_vb/trajectory_anchors_256.npy", vocab[::32, 4::5]),
                        (devkit / "data" / "cluster_points_8192_.npy", vocab[:, -1].astype(np.float64))):
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, array)
    env = {**os.environ, "D": str(tmp_path / "ds"), "OPENSCENE_DATA_ROOT": str(openscene),
           "NUPLAN_MAPS_ROOT": str(world / "maps"), "NAVSIM_DEVKIT_ROOT": str(devkit), "WOTE_ROOT": str(wote),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(["bash", "-e", "-c", label_commands()], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "note:" not in done.stdout  # every export found its consumer's own setting
    tokens = 27
    # GTRS / ZTRS: pdm_gt_path, vocab_path
    with open(openscene / "traj_pdm_v2" / "ori" / "navtrain_8192.pkl", "rb") as f:
        labels = pickle.load(f)
    assert len(labels) == tokens and all(set(v) == GTRS_KEYS for v in labels.values())
    assert all(a.dtype == np.float16 and a.shape == (8192,) for v in labels.values() for a in v.values())
    assert np.array_equal(np.load(openscene / "traj_final" / "8192.npy"), vocab)
    # ZTRS gen_vocab_score (pdm_score_full_v2, PROGRESS_MODE=gen_gt): one token at K = 8192, more at every 32nd entry
    for name in ("ztrs_k8192", "ztrs_k256"):
        theirs = oracle(name)
        stride = int(theirs.pop("stride")["array1"])
        assert theirs and set(theirs) <= set(labels)
        for token, keys in theirs.items():
            assert set(keys) == GTRS_KEYS
            for key, want in keys.items():
                got = labels[token][key][::stride]
                assert got.dtype == want.dtype == np.float16 and got.shape == want.shape, (name, token, key)
                assert np.array_equal(got, want), (name, token, key, int((got != want).sum()))
    # WoTE: sim_reward_dict_path, cluster_file_path
    planning_vb = wote / "dataset" / "extra_data" / "planning_vb"
    scores = np.load(planning_vb / "formatted_pdm_score_256.npy", allow_pickle=True).item()
    assert len(scores) == tokens and all(len(v["trajectory_scores"][0]["score"]) == 256 for v in scores.values())
    assert np.array_equal(np.load(planning_vb / "trajectory_anchors_256.npy"), vocab[::32, 4::5])
    # WoTE gen_multi_trajs_pdm_score (pdm_score_multi_trajs, 40-pose proposals), every token and key
    theirs = oracle("wote_k256")
    assert set(theirs) == set(scores)
    for token, keys in theirs.items():
        ours = scores[token]["trajectory_scores"][0]
        assert set(ours) == set(keys)
        for key, want in keys.items():
            np.testing.assert_allclose(np.asarray(ours[key], dtype=float), want, rtol=0, atol=WOTE_ATOL, err_msg=f"{token} {key}")
    # GoalFlow: dac_label_path, voc_path
    npz = sorted((devkit / "dac_label").glob("*.gz.npz"))
    assert len(npz) == tokens
    with np.load(npz[0]) as data:
        assert data["array1"].shape == (8192,) and set(np.unique(data["array1"])) <= {0.0, 1.0}
    # GoalFlow run_dac_score (dac_score over the goal points): every token it labels (its navtrain filter wants 12
    # future frames, so the log's last two scenes are not among them)
    theirs = oracle("goalflow_k8192")
    assert len(theirs) == tokens - 2 and set(theirs) <= {p.name.split(".")[0] for p in npz}
    for token, keys in theirs.items():
        with np.load(devkit / "dac_label" / f"{token}.gz.npz") as data:
            assert np.array_equal(data["array1"], keys["array1"]), token
    assert np.array_equal(np.load(devkit / "data" / "cluster_points_8192_.npy"), vocab[:, -1].astype(np.float64))
