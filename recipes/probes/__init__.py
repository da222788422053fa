"""Probes: small diagnostics that read a finished or running run's checkpoint and print what they find.

Run them through ``recipes/probe.py`` (``python recipes/probe.py <probe> --help``). Each probe is a module with a
``main(argv)`` and the functions its tests call; probes share code only through ``edail_common.restore``
(:func:`~edail_common.restore.restore_run`, :func:`~edail_common.restore.draw_logits`,
:func:`~edail_common.restore.averaged_d`, :func:`~edail_common.restore.shifted_logits`) and the library, never
through each other.
"""
