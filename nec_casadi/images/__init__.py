"""Images to tracks (Section 7.1): calibration, corners, matching, LMedS, tracking."""
