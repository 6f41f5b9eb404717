"""SUMO and the environment: the generated scenario, the one module that imports libsumo
(sumo_sim), the Gymnasium environment, rollouts and the caches.
"""
