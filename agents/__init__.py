"""Learned agents for tocc_env: the SB3 adapter, training, shipped models, the ``tocc`` command."""
