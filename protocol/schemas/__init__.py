"""Protobuf schema of the wire contract (``echo_hri.proto``) and its generated Python code.

``echo_hri_pb2.py`` is generated and committed; regenerate with
``python -m protocol.schemas.generate`` after editing the .proto (a test checks they agree).
"""
