"""One run of a scene from start to stop: set-up, the time loop with its per-step checks
(finite, folded, mesh quality, well-posedness, energy), how a run stops on a signal or a full
disk and what it keeps, and the well-posedness analysis of a gauge/time-derivative pair.
"""
