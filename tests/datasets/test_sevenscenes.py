import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from locbench.cameras import PinholeCamera
from locbench.datasets import get_dataset
from locbench.errors import DatasetError
from locbench.geometry import Pose


def write_seven_scenes(root, scene="chess", train=(1, 2), test=(3,), frames=3, seed=0):
    rng = np.random.default_rng(seed)
    folder = root / scene
    truth = {}
    for seq in (*train, *test):
        seq_dir = folder / f"seq-{seq:02d}"
        seq_dir.mkdir(parents=True)
        for i in range(frames):
            world_from_cam = np.eye(4)
            world_from_cam[:3, :3] = Rotation.random(
                random_state=int(rng.integers(1 << 31))
            ).as_matrix()
            world_from_cam[:3, 3] = rng.normal(size=3)
            stem = f"frame-{i:06d}"
            np.savetxt(seq_dir / f"{stem}.pose.txt", world_from_cam, fmt="%.17g", delimiter="\t")
            cv2.imwrite(
                str(seq_dir / f"{stem}.color.png"), rng.integers(0, 255, (48, 64, 3), np.uint8)
            )
            cv2.imwrite(str(seq_dir / f"{stem}.depth.png"), np.full((48, 64), 65535, np.uint16))
            truth[f"seq-{seq:02d}/{stem}.color.png"] = world_from_cam
    (folder / "TrainSplit.txt").write_text("".join(f"sequence{s}\n" for s in train))
    (folder / "TestSplit.txt").write_text("".join(f"sequence{s}\n" for s in test))
    return folder, truth


def test_loader_recovers_camera_to_world_poses(tmp_path):
    folder, truth = write_seven_scenes(tmp_path / "7Scenes")
    dataset = get_dataset("7scenes")
    assert dataset.scene_names(tmp_path / "7Scenes") == ["chess"]
    scene = dataset.load_scene(tmp_path / "7Scenes", "chess")
    assert [s.name for s in scene.train] == ["seq-01", "seq-02"] and [
        s.name for s in scene.test
    ] == ["seq-03"]
    assert scene.environment == "indoor"
    for frame in scene.train_frames + scene.test_frames:
        world_from_cam = truth[frame.name]
        expected = Pose.from_matrix(np.linalg.inv(world_from_cam))
        np.testing.assert_allclose(frame.cam_from_world.matrix(), expected.matrix(), atol=1e-9)
        np.testing.assert_allclose(frame.cam_from_world.centre, world_from_cam[:3, 3], atol=1e-12)
    # 64x48 images: the 525 px focal of 640x480 scales with the width.
    assert scene.train_frames[0].camera == PinholeCamera(64, 48, 52.5, 52.5, 32, 24)


def test_bad_split_and_pose_files_are_named(tmp_path):
    folder, _ = write_seven_scenes(tmp_path)
    (folder / "TestSplit.txt").write_text("sequence3\nseq4\n")
    with pytest.raises(DatasetError, match=r"TestSplit.txt:2: expected 'sequenceN'"):
        get_dataset("7scenes").load_scene(tmp_path, "chess")
    (folder / "TestSplit.txt").write_text("sequence3\n")
    (folder / "seq-01/frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n")
    with pytest.raises(DatasetError, match=r"frame-000001.pose.txt:3: expected 4 columns"):
        get_dataset("7scenes").load_scene(tmp_path, "chess")
    (folder / "seq-01/frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n")
    with pytest.raises(DatasetError, match=r"frame-000001.pose.txt: matrix has NaN"):
        get_dataset("7scenes").load_scene(tmp_path, "chess")
    (folder / "TrainSplit.txt").unlink()
    with pytest.raises(DatasetError, match="unknown scene 'chess'"):
        get_dataset("7scenes").load_scene(tmp_path, "chess")
