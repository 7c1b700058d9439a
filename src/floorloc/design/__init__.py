"""Designing a floor before building it: single-frame bound maps (``bounds``) and the sensor-layout search
(``layout``)."""
