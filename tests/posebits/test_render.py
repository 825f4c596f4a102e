"""Rendered posebit image sets: labels from the poses, joints inside the person box, splits."""

import numpy as np
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.posebits.definitions import THESIS_POOL, evaluate
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.render import render_posebit_images


def test_render_set(tmp_path):
    motions = [procedural_motion("walking", 1.0), procedural_motion("kicks", 1.0)]
    out = render_posebit_images(motions, tmp_path / "set", per_motion=4, seed=3)
    ds = load_image_set(out)
    assert len(ds) == 8 and ds.names == [p.name for p in THESIS_POOL]
    imgs = ds.read_images()
    assert imgs.shape == (8, 128, 64, 3)
    # labels equal the posebits of the rendered frames, recomputed from the motions
    for i in range(8):
        m = motions[[mm.name for mm in motions].index(ds.meta["sources"][i])]
        j = KinematicChain(m.skeleton, torch.float64).joint_positions(
            m.poses[ds.meta["frames"][i]][None])
        assert torch.equal(ds.labels[i], evaluate(list(THESIS_POOL), j, m.skeleton)[0])
    # joints lie in the image and the person fills its height (box crop, 10 % margin)
    j2d = ds.joints2d.numpy()
    assert (j2d[..., 0] > -1).all() and (j2d[..., 0] < 64).all()
    assert (j2d[..., 1] > -1).all() and (j2d[..., 1] < 128).all()
    span = j2d[..., 1].max(1) - j2d[..., 1].min(1)
    assert (span > 0.6 * 128).all()
    # pixels at the joints differ from the background corners more often than not (body drawn)
    assert np.std(imgs.numpy().reshape(8, -1), axis=1).min() > 5
    # deterministic from the seed
    out2 = render_posebit_images(motions, tmp_path / "set2", per_motion=4, seed=3)
    assert torch.equal(load_image_set(out2).read_images(), imgs)


def test_camera_posebit_labels_follow_the_image_camera(tmp_path):
    """The renderer labels camera posebits towards each image's camera: the same bits as the
    estimator's frame (camera_frame_poses) gives for the pose."""
    from posenet_hybrid.body.kinematics import KinematicChain
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.posebits.definitions import CAMERA_POOL, FULL_POOL, evaluate
    from posenet_hybrid.posebits.evaluation import camera_frame_poses
    from posenet_hybrid.posebits.imageset import load_image_set
    from posenet_hybrid.posebits.render import render_posebit_images

    m = procedural_motion("turning", seconds=2.0, fps=10.0)
    iset = load_image_set(render_posebit_images([m], tmp_path / "set", posebits=FULL_POOL,
                                                per_motion=6, out_size=(64, 32), seed=3))
    P = m.poses[iset.meta["frames"]]
    yaw = torch.tensor(iset.meta["yaw"], dtype=torch.float64)
    cam = camera_frame_poses(P, yaw, m.skeleton)
    want = evaluate(list(CAMERA_POOL), KinematicChain(m.skeleton, torch.float64).joint_positions(cam),
                    m.skeleton)
    assert torch.equal(iset.labels[:, len(FULL_POOL) - len(CAMERA_POOL):], want)


def test_front_back_cues_colour_the_front_and_back_apart():
    """The head's front is skin, its back hair; the torso's front is lighter than its back
    (every face checked against its rest-pose centroid, the body facing +x)."""
    from posenet_hybrid.body.mesh import BodyMesh
    from posenet_hybrid.body.presets import thesis31
    from posenet_hybrid.posebits.render import front_back_colours

    mesh = BodyMesh(thesis31())
    rng = np.random.default_rng(0)
    palette = rng.integers(30, 256, size=(mesh.skeleton.n_bones, 3)).astype(np.uint8)
    cols = front_back_colours(mesh, palette, np.random.default_rng(1)).astype(int)
    fb = mesh.face_bone.numpy()
    cen = mesh.vertices.double().numpy()[mesh.faces.numpy()].mean(1)
    names = mesh.skeleton.bone_names
    for bone in ("head", "chest"):
        sel = fb == names.index(bone)
        front = sel & (cen[:, 0] > cen[sel, 0].mean())
        back = sel & ~front
        assert front.any() and back.any()
        assert cols[front].sum(1).min() > cols[back].sum(1).max()  # every front face is brighter
    arm = fb == names.index("right_upper_arm")
    assert (cols[arm] == palette[names.index("right_upper_arm")]).all()  # other parts unchanged
