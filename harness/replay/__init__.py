"""Logs through the estimators and an EKF: inputs (our flight logs and field logs), the embedded EKF, PX4 ekf2, the figures, the HTML report; captures through the estimators (``estimate``)."""
