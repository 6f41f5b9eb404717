"""What the notebooks and the report use: the experiments of each profile, the ablation
studies, the report, the figures, the artifacts by name and the one-command reproduction.
"""
