"""The rclpy nodes of the ProbeMDE graph; each module has a ``main()`` console entry point."""
