"""The README's label commands (GTRS / ZTRS, WoTE, GoalFlow) run as written, in a shell, on a one-log world laid
out like the consumers' install docs; the files land at their default config paths and load as they load them."""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"
GTRS_KEYS = {"no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance",
             "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort", "pdm_score"}


def label_commands() -> str:
    """The first bash block of the README's label section, verbatim."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Using clear-data labels"):]
    return re.search(r"```bash\n(.*?)```", section, re.S).group(1)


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
    # WoTE: sim_reward_dict_path, cluster_file_path
    planning_vb = wote / "dataset" / "extra_data" / "planning_vb"
    scores = np.load(planning_vb / "formatted_pdm_score_256.npy", allow_pickle=True).item()
    assert len(scores) == tokens and all(len(v["trajectory_scores"][0]["score"]) == 256 for v in scores.values())
    assert np.array_equal(np.load(planning_vb / "trajectory_anchors_256.npy"), vocab[::32, 4::5])
    # GoalFlow: dac_label_path, voc_path
    npz = sorted((devkit / "dac_label").glob("*.gz.npz"))
    assert len(npz) == tokens
    with np.load(npz[0]) as data:
        assert data["array1"].shape == (8192,) and set(np.unique(data["array1"])) <= {0.0, 1.0}
    assert np.array_equal(np.load(devkit / "data" / "cluster_points_8192_.npy"), vocab[:, -1].astype(np.float64))
