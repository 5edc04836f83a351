add_subdirectory(estimator)
add_subdirectory(store)
add_subdirectory(sim)
