"""The trajectory store (thesis 3.4.1, 3.4.5): ORM models, sample-block encoding, stream layouts, migrations."""
