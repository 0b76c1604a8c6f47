# dp-hil: a sample the recorder received on a key whose message type it does not know.
# Recorded on /{key}; hil play republishes the payload on the key, unwrapped.

# Definition version; bumped on any change to the fields below.
uint8 VERSION = 1

# The Zenoh key the sample came on.
string key
# Its payload, byte for byte as received.
uint8[] payload
