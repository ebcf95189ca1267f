"""MCAP recording in the ROS 2 profile (CDR messages, ``ros2msg`` schemas).

* :class:`EpisodeWriter` -- write one episode file (``.partial`` until closed, chunked).
* :func:`recover` -- rebuild a finished file from an interrupted ``.partial`` one.
* :func:`message_definition`, :func:`type_hash` -- schema text and RIHS01 hash of a type, from
  ``rosbags``' ROS 2 Kilted typestore.
"""
from .mcap_writer import (
                          PARTIAL_SUFFIX,
                          ROS_DISTRO,
                          EpisodeWriter,
                          qos_metadata,
                          read_counts,
                          read_metadata,
                          recover,
)
from .msgdefs import import_message, message_definition, normalize_type, type_hash

__all__ = ['EpisodeWriter', 'recover', 'read_counts', 'read_metadata', 'qos_metadata',
           'message_definition', 'type_hash', 'normalize_type', 'import_message',
           'PARTIAL_SUFFIX', 'ROS_DISTRO']
