"""engine.skeleton: the contract's joint order, a tree that reaches every joint, bones and rest pose."""

import numpy as np

from engine import skeleton as sk

CONTRACT_ORDER = ("head neck l_shoulder l_elbow l_wrist l_hand r_shoulder r_elbow r_wrist r_hand t10 root "
                  "l_hip l_knee l_ankle l_foot l_toe r_hip r_knee r_ankle r_foot r_toe").split()


def test_joint_names_and_qualisys_names_follow_the_contract():
    assert list(sk.JOINTS) == CONTRACT_ORDER
    assert sk.QUALISYS_NAMES[0] == "Head" and sk.QUALISYS_NAMES[13] == "lknee" and sk.QUALISYS_NAMES[19] == "rank"
    assert len(sk.QUALISYS_NAMES) == 22 and len(set(sk.QUALISYS_NAMES)) == 22


def test_parents_form_one_tree_rooted_at_root():
    assert sk.PARENTS.count(-1) == 1 and sk.PARENTS[sk.ROOT] == -1
    for j in range(22):  # every joint reaches the root without a cycle
        seen, k = set(), j
        while k != -1:
            assert k not in seen
            seen.add(k)
            k = sk.PARENTS[k]
    assert len(sk.BONES) == 21
    names = {(sk.JOINTS[p], sk.JOINTS[c]) for p, c in sk.BONES}
    assert {("root", "t10"), ("t10", "neck"), ("neck", "head"), ("l_wrist", "l_hand"), ("r_ankle", "r_foot"),
            ("r_foot", "r_toe"), ("root", "l_hip")} <= names


def test_rest_pose_is_upright_and_about_1_7_m_tall():
    world = sk.REST_POSE_WORLD_M
    height = world[sk.INDEX["head"], 2] + 0.1 - world[:, 2].min()  # head marker ~10 cm under the crown
    assert 1.6 < height < 1.85
    assert world[:, 2].min() >= 0.0  # on the floor, not through it
    assert world[sk.INDEX["l_shoulder"], 0] < 0 < world[sk.INDEX["r_shoulder"], 0]  # facing +Y, right is +X
    assert np.allclose(sk.REST_POSE_M[sk.ROOT], 0.0)


def test_bone_lengths_and_root_centre_on_a_moved_pose():
    rng = np.random.default_rng(0)
    motion = sk.REST_POSE_M[None] + rng.normal(0, 1, (5, 1, 3))  # the whole body translated
    lengths = sk.bone_lengths(motion)
    assert lengths.shape == (5, 21)
    assert np.allclose(lengths, sk.bone_lengths(sk.REST_POSE_M)[None])
    k = [c for _, c in sk.BONES].index(sk.INDEX["head"])
    assert np.isclose(lengths[0, k], np.linalg.norm(sk.REST_POSE_M[0] - sk.REST_POSE_M[1]))
    centred = sk.root_centre(motion)
    assert np.allclose(centred[:, sk.ROOT], 0.0) and np.allclose(centred, sk.REST_POSE_M[None])


def test_as_motion_accepts_flat_poses_and_rejects_other_shapes():
    flat = np.arange(2 * 66, dtype=float).reshape(2, 66)
    assert sk.as_motion(flat).shape == (2, 22, 3) and sk.as_motion(flat)[1, 0, 0] == 66
    try:
        sk.as_motion(np.zeros((3, 21, 3)))
    except ValueError:
        pass
    else:
        raise AssertionError("a 21-joint array must be refused")


def test_project_to_bones_restores_lengths_and_keeps_directions():
    from engine.skeleton import BONES, INDEX, REST_POSE_M, joint_bone_lengths, project_to_bones
    rng = np.random.default_rng(0)
    lengths = joint_bone_lengths(REST_POSE_M)
    noisy = REST_POSE_M[None] + rng.normal(0, 0.03, (5, 22, 3))
    noisy -= noisy[:, [INDEX["root"]]]
    fixed = project_to_bones(noisy, lengths)
    for p, j in BONES:
        got = np.linalg.norm(fixed[:, j] - fixed[:, p], axis=-1)
        np.testing.assert_allclose(got, lengths[j], rtol=1e-12)
        # the direction of each bone is the noisy pose's own
        want_dir = (noisy[:, j] - noisy[:, p]) / np.linalg.norm(noisy[:, j] - noisy[:, p], axis=-1, keepdims=True)
        np.testing.assert_allclose((fixed[:, j] - fixed[:, p]) / lengths[j], want_dir, atol=1e-12)
    np.testing.assert_array_equal(fixed[:, INDEX["root"]], noisy[:, INDEX["root"]])
    np.testing.assert_allclose(project_to_bones(REST_POSE_M, lengths), REST_POSE_M, atol=1e-12)
