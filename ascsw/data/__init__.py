"""Synthetic cross-view data (numpy/OpenCV only): top-down training images, oblique test sequences.

The paper's data are not public, so the generator reproduces its setting: cables seen from above by a
manipulator camera for training, and from a mobile robot's tilted RealSense for testing, with the
distractors (baseboards, seams, thresholds, thin shadows) that fool a network trained top-down.
"""
