"""Studies of the method, apart from the product: never installed, never imported by it."""
