"""`dmp-impedance demo`: placeholder registration, replaced by the real main job below."""
