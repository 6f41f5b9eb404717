"""The model's mathematics, pure numpy: the state layout, the reward and k(v), the cells, the
macroscopic model and its Kalman filter. Imports only the configs.
"""
