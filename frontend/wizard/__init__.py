"""The technician's recalibration wizard (viser), talking to the station over REST only."""
