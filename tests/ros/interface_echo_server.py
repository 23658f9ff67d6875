"""A stand-alone PredictCosts double, run as a child process by the interface tests."""
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dual_arm_msgs.srv import PredictCosts
from interface_fixtures import predict_costs_echo


class EchoServer(Node):
    def __init__(self):
        super().__init__('interface_echo_server')
        self.service = self.create_service(PredictCosts, 'cost_predictor/predict_costs',
                                           predict_costs_echo)
        self.get_logger().info('ready')


def main(args=None):
    rclpy.init(args=args)
    node = EchoServer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
