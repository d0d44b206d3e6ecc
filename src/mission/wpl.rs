//! QGC WPL 110 files <-> MISSION_ITEM_INT lists.
