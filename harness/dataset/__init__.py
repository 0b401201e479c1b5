"""U-Net data from the emulator: randomised scenes, lidar slices and masks, build and relabel, and the training command on it."""
