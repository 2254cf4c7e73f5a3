"""Left-right mirror symmetry of a body, for mirror augmentation of replay batches and SAC's symmetry loss.

A walker that is its own mirror image across its sagittal plane (the x-z plane it walks along) moves
the same way from a mirrored state under a mirrored action, and earns the same reward. So every
stored transition (s, a, r, s') stands for a second one, (Ms, Ma, r, Ms'): feeding both teaches the
critic and the policy that a right step and a left step are one skill, which favours the symmetric
gaits these bodies can have (Abdolhosseini et al. 2019, "On Learning Symmetric Locomotion", their
DUP). The symmetry loss asks it of the policy directly: pi(s) = M pi(Ms) (Yu, Turk & Liu 2018).
A mirror map is a permutation of a vector's entries with a sign on each: left and right entries
trade places; an entry that measures motion across the plane (a lateral velocity, a roll, a twist
about the vertical) changes sign. Partners share their sign, so each map is its own inverse and its
own transpose.

The joint signs follow from each hinge's axis a: the mirror of a rotation by q about a is one by q
about -Ma (an axis is a pseudovector), with M = diag(1, -1, 1). A joint whose mirror partner's axis is
-Ma keeps its angle's sign, one whose partner's axis is Ma (or itself, for a joint on the plane whose
axis lies in it) flips it. tests/test_mirror.py checks every sign against the simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from arise.buffers import Batch
from arise.errors import ConfigError


@dataclass(frozen=True)
class SignedPermutation:
    """y = sign * x[index]: entry i of the mirror is entry index[i] of the original, times sign[i]."""
    index: np.ndarray
    sign: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x[..., self.index] * self.sign).astype(x.dtype, copy=False)

    def on(self, device: torch.device) -> Callable[[torch.Tensor], torch.Tensor]:
        """The same map on torch tensors held on `device`."""
        index, sign = torch.as_tensor(self.index, device=device), torch.as_tensor(self.sign, device=device)
        return lambda x: x[..., index] * sign.to(x.dtype)


@dataclass(frozen=True)
class Mirror:
    obs: SignedPermutation
    actions: SignedPermutation

    def batch(self, batch: Batch) -> Batch:
        """The batch with its second half mirrored. Sampled transitions are independent, so this is a
        coin per transition with exactly half heads; rewards, flags, weights and slots are mirror-blind."""
        half = len(batch.rewards) // 2

        def second_half_mirrored(x: np.ndarray, mirror: SignedPermutation) -> np.ndarray:
            return np.concatenate([x[:half], mirror(x[half:])])

        return batch._replace(obs=second_half_mirrored(batch.obs, self.obs),
                              actions=second_half_mirrored(batch.actions, self.actions),
                              next_obs=second_half_mirrored(batch.next_obs, self.obs))


def joint_mirror(names: list[str], flipped: set[str]) -> SignedPermutation:
    """Joints named right_* and left_* trade places; those named in `flipped` (without their side) change sign."""
    def partner(name: str) -> str:
        for side, other in (("right_", "left_"), ("left_", "right_")):
            if name.startswith(side):
                return other + name.removeprefix(side)
        return name

    index = [names.index(partner(name)) for name in names]
    sign = [-1.0 if name.removeprefix("right_").removeprefix("left_") in flipped else 1.0 for name in names]
    return SignedPermutation(np.array(index), np.array(sign, dtype=np.float32))


# PyBullet's humanoid (humanoid_symmetric.xml), its observation (WalkerBase.calc_state): height,
# sin and cos of the angle to the target (on the plane: the sine flips), body-frame velocity x y z,
# roll, pitch; then each joint's position and speed in turn; then the feet's contacts, right and left.
HUMANOID_JOINTS = ["abdomen_z", "abdomen_y", "abdomen_x", "right_hip_x", "right_hip_z", "right_hip_y", "right_knee",
                   "left_hip_x", "left_hip_z", "left_hip_y", "left_knee", "right_shoulder1", "right_shoulder2",
                   "right_elbow", "left_shoulder1", "left_shoulder2", "left_elbow"]
# abdomen z and x turn about axes in the plane; each shoulder's partner axis is its mirror image
HUMANOID_FLIPPED = {"abdomen_z", "abdomen_x", "shoulder1", "shoulder2"}


def _bullet_humanoid() -> Mirror:
    joints = joint_mirror(HUMANOID_JOINTS, HUMANOID_FLIPPED)
    head_sign = [1, -1, 1, 1, -1, 1, -1, 1]  # the head's 8 entries stay in place
    n = len(HUMANOID_JOINTS)
    # joint j's position and speed sit at 8 + 2j and 9 + 2j, both mirrored as the joint is
    joint_index = (8 + 2 * joints.index[:, None] + np.arange(2)).ravel()
    obs = SignedPermutation(np.concatenate([np.arange(8), joint_index, [9 + 2 * n, 8 + 2 * n]]),
                            np.concatenate([head_sign, np.repeat(joints.sign, 2), [1.0, 1.0]]).astype(np.float32))
    return Mirror(obs, joints)


MIRRORS = {"HumanoidBulletEnv-v0": _bullet_humanoid()}


def mirror_for(env_id: str, fix: str) -> Mirror:
    """The mirror of a Gymnasium id's body, or a ConfigError naming the bodies that have one and `fix`,
    the settings that do without it."""
    if env_id not in MIRRORS:
        raise ConfigError(f"no left-right mirror is known for {env_id} (known: {', '.join(MIRRORS)}); set {fix}")
    return MIRRORS[env_id]
