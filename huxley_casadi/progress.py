"""Console progress with elapsed and remaining time for the long workflows."""
