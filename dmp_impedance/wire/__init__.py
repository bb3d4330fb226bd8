"""ROS message encoding, no node needed: message definitions and type hashes (:mod:`.msgdefs`),
type lookup (:mod:`.message_types`), CDR (de)serialization and canonicalisation
(:mod:`.serialization`), in-place CDR reading and templated publishing for the 1 kHz loops
(:mod:`.cdr`, :mod:`.templates`).
"""
