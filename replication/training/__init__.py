"""Training runs: the training loop, parallel runs over processes or Ray, and trustworthy run
folders (locks, manifests, checkpoints).
"""
