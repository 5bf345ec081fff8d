"""The real-time loop: read → estimate → control → safety → write, paced by a clock."""
