"""What is measured: the Krauss baseline, the evaluation of every controller, the model
validation, the calibration and the learning-curve analysis.
"""
