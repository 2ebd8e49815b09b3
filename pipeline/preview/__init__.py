"""Pictures for people: head sheets, thumbnails, contact sheets (built on `pipeline.render`)."""
