"""The bad-input suite (issue 7, part 5): every key the edge and the robots subscribe to fed with bad
payloads, bad goals, bad files; the edge keeps serving, counts each reject by reason and stays bounded."""
