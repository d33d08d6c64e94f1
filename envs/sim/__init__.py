"""The simulation layer below the tasks (``torchreps.envs.sim``).

* :mod:`.arm` — the 7-DoF arm's model file (iiwa-14 link offsets and limits), its
  pytorch-kinematics chain from the same file (:class:`~.arm.Kinematics`) and
  :func:`~.arm.arm_spec` to attach tools and scenes;
* :mod:`.execution` — batched execution of joint trajectories with ``mujoco.rollout``;
* :mod:`.physics` — contact laws, inverse kinematics and hitting demonstrations;
* :mod:`.render` — image strips and animations of any :class:`~torchreps.envs.MujocoTask`.

Tasks (:mod:`torchreps.envs`) build on this layer; it knows nothing of them.
"""
