"""The exit statuses of the `jaxphong` command, in one table for all of its commands: the
renderer's (`jaxphong.cli`) and fit, fit-many and demo (`fitting.cli`).

Imports nothing: the command reads it before anything that takes time is loaded.
"""

EXIT_OK = 0             # success; for a fit, converged, every parameter determined, no warning (`FitResult.ok`)
EXIT_BAD_INPUT = 2      # the command's own input (files, options, --out): one line on stderr, nothing written
EXIT_NOT_CONVERGED = 3  # a fit did not converge (step limit, diverged, failed)
EXIT_FLAGGED = 4        # a fit converged, but its result is not to be trusted (see its report)
EXIT_BAD_LINES = 5      # fit-many: one or more manifest lines were bad input, reported and skipped
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT): a fit's best values so far are written, marked "interrupted"
EXIT_TERMINATED = 143   # SIGTERM (128 + its number: a batch system's stop, `kill`), handled as Ctrl-C is
