"""rosbag2-compatible MCAP bags: writer, reader, info and recovery (no rclpy needed).

A *bag* is what ``ros2 bag record -s mcap`` (Jazzy) writes::

    demo/                      bag directory
      metadata.yaml            rosbag2_bagfile_information, version 9
      demo_0.mcap              MCAP, profile "ros2"

Inside the MCAP file: one Schema per message type (``name = pkg/msg/Type``, ``encoding =
ros2msg``, the complete ``.msg`` text as rosbag2 builds it, see :mod:`dmp_impedance.wire.msgdefs`),
one Channel per topic (``message_encoding = cdr``, metadata ``offered_qos_profiles`` = YAML
string with Jazzy string enums and ``topic_type_hash`` = ``RIHS01_...``), one Message per
sample with ``log_time`` = receive time [ns] and ``publish_time`` = source time [ns], chunk
compression (zstd by default), a full summary with statistics and indexes, and at close a
``rosbag2`` metadata record holding the complete serialized bag metadata.

Writing (:class:`~dmp_impedance.bags.writer.BagWriter`) takes already-serialized CDR bytes; recording nodes hand over
the bytes exactly as they came off the wire. :func:`dmp_impedance.wire.serialization.encode` turns an
rclpy message into clean
CDR (``rclpy.serialization.serialize_message`` leaves junk padding after trailing empty
``float64[]`` sequences, which ``rosbags`` rejects).

Reading (:mod:`dmp_impedance.bags.reader`) accepts a bag directory written by this
package or by rosbag2 from Humble to Jazzy (``metadata.yaml`` versions 4-9, string or integer
QoS enums, MCAP storage, optionally file-compressed ``.mcap.zstd``), a directory of
``<name>_<N>.mcap`` files without ``metadata.yaml``, or a bare ``.mcap`` file. Every problem
(missing path, unknown format, SQLite3 or ROS 1 bag, truncated file, corrupt chunk, bad
metadata) is a :class:`~dmp_impedance.bags.errors.BagError` whose message names the file and the problem.

A file cut short (the recorder was SIGKILLed, the disk filled up) has no footer or summary.
:func:`dmp_impedance.bags.reindex.reindex` salvages every complete record, rewrites the file with a summary (the
original is kept as ``<file>.truncated``) and rebuilds ``metadata.yaml``.

Modules: :mod:`.errors` (BagError), :mod:`.rosbag2_yaml` (YAML as rosbag2 writes it),
:mod:`.qos` (offered QoS profiles), :mod:`.metadata` (``metadata.yaml``), :mod:`.mcap_writer`
(the one MCAP writer), :mod:`.writer` (bag directories), :mod:`.reader` (read and inspect),
:mod:`.reindex` (repair), :mod:`.privacy` (raw-sEMG ``custom_data`` keys), :mod:`.filter`
(a copy without some topics, e.g. raw sEMG before sharing).
"""
