"""Dynamixel Protocol 2.0 over dynamixel_sdk: control tables, units, the bus."""
