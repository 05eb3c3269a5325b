"""What an instruction's words say, read from the words alone: the facets they use (``facets``), the words no
training instruction uses (``wording``), the sources a scene names (``source_names``)."""
