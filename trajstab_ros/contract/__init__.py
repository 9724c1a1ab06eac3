"""The topic contract: topics declared once (``topics``), their QoS (``qos``), the chain
codec (``codec``: CDR bytes <-> numpy, ROS-free) and the declaration of a node's ports from
the topic handles (``ports``).

``topics`` and ``codec`` import no rclpy; ``qos`` and ``ports`` do.
"""
