"""The thesis experiments (chapters 3-6 and beyond) as importable modules.

Each module has ``CONFIG``, ``QUICK``, ``TINY`` and ``main(argv) -> dict``; the scripts in the
repository's ``experiments/`` folder are thin shims over them.
"""
