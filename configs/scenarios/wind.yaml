# A 3 m/s wind from the south-west for every vehicle after 20 s, stronger after 60 s.
name: wind
events:
  - at: 20
    fault: wind
    vehicles: all
    north_m_s: 2.1
    east_m_s: 2.1
  - at: 60
    fault: wind
    vehicles: all
    north_m_s: 4.2
    east_m_s: 4.2
