"""MCAP recording in the ROS 2 profile (CDR messages, ``ros2msg`` schemas).

* :class:`EpisodeWriter` -- write one episode file (``.partial`` until closed, chunked).
* :func:`recover` -- rebuild a finished file from an interrupted ``.partial`` one.
* :func:`write_offline_episode` -- an offline (``origami-eval``) episode as the same topics.
* :func:`message_definition` -- full concatenated ``.msg`` definition of a type, found without
  the ament index.
"""
from .mcap_writer import PARTIAL_SUFFIX, EpisodeWriter, qos_metadata, read_counts, recover
from .msgdefs import import_message, message_definition, normalize_type
from .offline import write_offline_episode

__all__ = ['EpisodeWriter', 'recover', 'read_counts', 'qos_metadata', 'message_definition',
           'normalize_type', 'import_message', 'PARTIAL_SUFFIX', 'write_offline_episode']
