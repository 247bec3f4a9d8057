"""Learned ERA controller: DDPG with the Wolpertinger architecture (PyTorch, CPU).

Modules (no rclpy anywhere):

* :mod:`.neighbours` -- k-nearest action lookup (``integer``, ``hamming``, ``torque``)
* :mod:`.agent` -- :class:`WolpertingerConfig`, :class:`WolpertingerAgent`, replay buffer
* :mod:`.checkpoint` -- the ``era-wolpertinger`` artifact format (:mod:`era_controller.artifacts`),
  :func:`save_checkpoint`, :func:`load_checkpoint_policy`
* :mod:`.train` -- :func:`train` and the ``era train`` subcommand
"""
