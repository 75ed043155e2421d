"""The run machinery: chunks, checkpoints, resume, workers, compile sharing, the seed axis
over devices, signals, run directories and metrics files. It knows nothing of Q-values:
it plays a learner's ``(init, run_chunk)`` and saves what they return.
"""
