"""Simulated test platforms that exercise the whole framework without a robot.

:mod:`platforms.slider_panel` is a point end effector operating a panel of three
interlocked sliders (a safety interlock: at most one slider may be on); it implements the
:class:`~bop_core.protocols.Platform` protocol with a perception stack, a control prior
and the augmentation projection. :mod:`platforms.operator_model` is the scripted human
operator that records skill demonstrations on it, with the ground-truth metadata the
reference annotator reads.

The tests put ``tests/`` on ``sys.path`` (pytest's default ``rootdir`` import mode), so
this package is imported as ``platforms``.
"""
