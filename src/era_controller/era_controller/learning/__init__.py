"""Learned ERA controller: DDPG with the Wolpertinger architecture (PyTorch, CPU).

Modules (no rclpy anywhere):

* :mod:`.neighbours` -- k-nearest action lookup (``integer``, ``hamming``, ``torque``)
* :mod:`.agent` -- :class:`WolpertingerConfig`, :class:`WolpertingerAgent`, replay buffer
* :mod:`.checkpoint` -- safetensors + JSON checkpoints, :func:`load_checkpoint_policy`,
  :func:`pretrained_path`
* :mod:`.train` -- :func:`train` and the ``era train`` subcommand
"""
