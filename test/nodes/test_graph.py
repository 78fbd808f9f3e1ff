"""Who listens (projective_servo.nodes.graph): the bag recorder alone is nobody to send a command to."""
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from trajectory_msgs.msg import JointTrajectory

from projective_servo import topics
from projective_servo.nodes.graph import listened_to, recorder_subscribes
from projective_servo.testing import spin_until


def test_a_publisher_is_listened_to_only_by_a_matched_subscriber_other_than_the_recorder(ros_context):
    from rclpy.executors import SingleThreadedExecutor
    sender = Node('sender', context=ros_context)
    pub = sender.create_publisher(JointTrajectory, topics.TRAJECTORY, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = [sender]
    try:
        recorder = Node(topics.RECORDER_NODE, context=ros_context)
        nodes.append(recorder)
        recorder.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None, 10)
        for node in nodes:
            executor.add_node(node)
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1
                          and recorder_subscribes(sender, topics.TRAJECTORY), 10.0)
        assert not listened_to(sender, pub)                 # matched, but only the recorder
        # a subscription the publisher cannot match (it asks for transient local) is not yet a listener
        deaf = Node('deaf_arm', context=ros_context)
        nodes.append(deaf)
        deaf.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None,
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        executor.add_node(deaf)
        assert spin_until(executor, lambda: len(sender.get_subscriptions_info_by_topic(topics.TRAJECTORY)) == 2,
                          10.0)
        assert not listened_to(sender, pub) and pub.get_subscription_count() == 1
        arm = Node('arm', context=ros_context)
        nodes.append(arm)
        arm.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None, 10)
        executor.add_node(arm)
        assert spin_until(executor, lambda: len(sender.get_subscriptions_info_by_topic(topics.TRAJECTORY)) == 3,
                          10.0)
        assert not listened_to(sender, pub)                 # the deaf one never matches: all must have matched
        executor.remove_node(deaf)
        deaf.destroy_node()
        nodes.remove(deaf)
        assert spin_until(executor, lambda: listened_to(sender, pub), 10.0)
        assert pub.get_subscription_count() == 2
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def test_rosbag2s_recorder_is_no_listener_either(ros_context):
    """``ros2 bag record`` (node rosbag2_recorder) records the commands but moves no arm."""
    from rclpy.executors import SingleThreadedExecutor
    sender = Node('sender', context=ros_context)
    pub = sender.create_publisher(JointTrajectory, topics.TRAJECTORY, 10)
    recorder = Node('rosbag2_recorder', context=ros_context)
    recorder.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = [sender, recorder]
    try:
        for node in nodes:
            executor.add_node(node)
        assert spin_until(executor, lambda: pub.get_subscription_count() == 1, 10.0)
        assert not listened_to(sender, pub) and not recorder_subscribes(sender, topics.TRAJECTORY)
        arm = Node('arm', context=ros_context)
        nodes.append(arm)
        arm.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None, 10)
        executor.add_node(arm)
        assert spin_until(executor, lambda: listened_to(sender, pub), 10.0)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
