"""The synthetic driving world: roads, scenery, traffic, a camera renderer, the vehicle and a
human-like driver; drive generation in the product's drive format; and the car as a separate
bus participant (the plant) with the drive-by-wire kit's command checks, plus reference
controllers to close the loop. It talks to the rest of the product only through the bus and
the camera stream, as a real car would. See docs/sim.md.
"""
