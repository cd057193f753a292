"""Run directories: the TOML config, the chunks and the executors that run them, checkpoints, the writer's lock,
the run directory's files (runfiles: every path written once), its status, resume and growth, the shipped scenes.
"""
