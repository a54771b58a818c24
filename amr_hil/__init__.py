"""amr-hil: path tracking for a differential-drive robot on LM629 motion controllers.

Importing it has no side effects; process-wide settings (the OpenBLAS thread count) are made by
the commands that need them (``amr_hil.cli.SINGLE_BLAS_THREAD``).
"""

__version__ = "0.1.0"
