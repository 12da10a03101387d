"""What keeps the base from hitting things: the obstacle gate on the path driven (and, later, the collision monitor)."""
