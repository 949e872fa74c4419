//! Planning stage: picking order, ID freeze, harvest log.
